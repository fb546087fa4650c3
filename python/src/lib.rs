//! The Python module `streetcross._native`: the engine's models, the robot
//! API (streaming tracker and fail-safe decision), each network alone and
//! the ROS 2 shaped outputs, with numpy arrays in and out. Inference runs
//! with the GIL released; every engine error is a `StreetcrossError`
//! carrying the engine's message.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use numpy::{
    IntoPyArray, PyArray1, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods,
};
use pyo3::create_exception;
use pyo3::exceptions::PyException;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use streetcross::Isa;
use streetcross::crossing::{
    CrossingPredictor, Decision as RustDecision, LightState, Mode, Reason, Safety, Verdict,
};
use streetcross::io::image::{PixelOrder, Rgb, Roi, decode_file};
use streetcross::io::weights::WeightFile;
use streetcross::kernels::ThreadPool;
use streetcross::nets::Network;
use streetcross::nets::arcp::{Arcp, ArcpInputs};
use streetcross::nets::attenet::Attenet;
use streetcross::nets::ia_tcnn::{IaTcnn, Prediction};
use streetcross::ros2;
use streetcross::scene::tracker::TrackerWindow;
use streetcross::scene::window::Window;
use streetcross::scene::{AgentClass, Detection};

create_exception!(
    _native,
    StreetcrossError,
    PyException,
    "An engine error: a file, an input or a config is not what it must be. The message says what, where and why."
);

fn engine(e: streetcross::Error) -> PyErr {
    StreetcrossError::new_err(e.to_string())
}

fn invalid(message: impl Into<String>) -> PyErr {
    StreetcrossError::new_err(message.into())
}

enum Net {
    IaTcnn(IaTcnn),
    Attenet(Attenet),
    Arcp(Arc<Arcp>),
}

impl Net {
    fn tcnn(&self) -> Option<&IaTcnn> {
        match self {
            Net::IaTcnn(n) => Some(n),
            Net::Arcp(a) => a.tcnn(),
            Net::Attenet(_) => None,
        }
    }

    fn attenet(&self) -> Option<&Attenet> {
        match self {
            Net::Attenet(n) => Some(n),
            Net::Arcp(a) => a.attenet(),
            Net::IaTcnn(_) => None,
        }
    }
}

/// A loaded network (IA-TCNN, AtteNet or ARCP), immutable and shared by
/// sessions and threads.
#[pyclass(frozen, module = "streetcross")]
struct Model {
    net: Arc<Net>,
}

fn load(file: &WeightFile) -> PyResult<Model> {
    let isa = Isa::selected().map_err(engine)?;
    let net = match Network::from_weights(file, isa).map_err(engine)? {
        Network::IaTcnn(n) => Net::IaTcnn(n),
        Network::Attenet(n) => Net::Attenet(n),
        Network::Arcp(n) => Net::Arcp(Arc::from(n)),
        Network::Ncp(_) | Network::Forest(_) => {
            return Err(invalid(format!(
                "{}: an NCP or forest file (the crossing baselines) is not served by the Python \
                 package; load an IA-TCNN, AtteNet or ARCP file",
                file.source()
            )));
        }
    };
    Ok(Model { net: Arc::new(net) })
}

#[pymethods]
impl Model {
    /// Loads a weight file; its config says which network it is.
    #[new]
    fn new(py: Python<'_>, path: std::path::PathBuf) -> PyResult<Model> {
        py.detach(|| WeightFile::open(&path).map_err(|e| e.to_string()))
            .map_err(invalid)
            .and_then(|f| load(&f))
    }

    /// A model from the bytes of a weight file.
    #[staticmethod]
    fn from_bytes(bytes: &[u8]) -> PyResult<Model> {
        load(&WeightFile::from_bytes(bytes, "<bytes>").map_err(engine)?)
    }

    /// "ia_tcnn", "attenet" or "arcp".
    #[getter]
    fn network(&self) -> &'static str {
        match &*self.net {
            Net::IaTcnn(_) => "ia_tcnn",
            Net::Attenet(_) => "attenet",
            Net::Arcp(_) => "arcp",
        }
    }

    /// Agent slots of the motion stream (None without one).
    #[getter]
    fn n_max(&self) -> Option<usize> {
        self.net.tcnn().map(|t| t.config().n_max)
    }

    /// Observed frames (None without a motion stream).
    #[getter]
    fn t_obs(&self) -> Option<usize> {
        self.net.tcnn().map(|t| t.config().t_obs)
    }

    /// Predicted steps (None without a motion stream).
    #[getter]
    fn t_pred(&self) -> Option<usize> {
        self.net.tcnn().map(|t| t.config().t_pred)
    }

    /// Features per agent and frame: 2 (x, y) or 5 (x, y, v, qw, qz).
    #[getter]
    fn features(&self) -> Option<usize> {
        self.net.tcnn().map(|t| t.config().features())
    }

    /// The config's frame interval in seconds, when it states one.
    #[getter]
    fn frame_interval(&self) -> Option<f32> {
        self.net.tcnn().and_then(|t| t.config().frame_interval)
    }

    /// Light class names, in the model's order (empty without AtteNet).
    #[getter]
    fn classes(&self) -> Vec<String> {
        self.net
            .attenet()
            .map(|a| a.config().classes.clone())
            .unwrap_or_default()
    }

    /// Side of AtteNet's square input, pixels (None without AtteNet).
    #[getter]
    fn image_size(&self) -> Option<usize> {
        self.net.attenet().map(|a| a.config().preprocess().size)
    }

    /// ARCP's threshold on P(cross) (None for other networks).
    #[getter]
    fn threshold(&self) -> Option<f32> {
        match &*self.net {
            Net::Arcp(a) => Some(a.config().threshold),
            _ => None,
        }
    }

    /// The `trained_on` text that says the weights are untrained, or None.
    #[getter]
    fn untrained(&self) -> Option<String> {
        let arcp = match &*self.net {
            Net::Arcp(a) => Some(a.config().trained_on.clone()),
            _ => None,
        };
        [
            arcp,
            self.net.tcnn().map(|t| t.config().trained_on.clone()),
            self.net.attenet().map(|a| a.config().trained_on.clone()),
        ]
        .into_iter()
        .flatten()
        .find(|t| streetcross::crossing::untrained(t))
    }

    fn __repr__(&self) -> String {
        format!("<streetcross.Model {}>", self.network())
    }
}

/// The robot API and the networks' buffers of one session.
struct Inner {
    net: Arc<Net>,
    threads: usize,
    robot: Option<Robot>,
    pool: Option<ThreadPool>,
    camera: Rgb,
    preprocessed: Vec<f32>,
    scratch: Vec<f32>,
}

struct Robot {
    predictor: CrossingPredictor,
    tracker: Option<TrackerWindow>,
    frame: Vec<Detection>,
}

impl Inner {
    fn pool(&mut self) -> Result<(), streetcross::Error> {
        if self.pool.is_none() {
            self.pool = Some(ThreadPool::new(self.threads)?);
        }
        Ok(())
    }
}

/// One workspace over a model: the streaming tracker and crossing decision
/// (ARCP), and each network alone. Safe to share between threads (calls
/// take turns); one session per thread runs them in parallel.
#[pyclass(frozen, module = "streetcross")]
struct Session {
    inner: Mutex<Inner>,
}

impl Session {
    fn lock(&self) -> PyResult<MutexGuard<'_, Inner>> {
        self.inner
            .lock()
            .map_err(|_| invalid("the session was poisoned by an earlier panic"))
    }
}

fn empty_rgb() -> Rgb {
    Rgb {
        width: 0,
        height: 0,
        data: Vec::new(),
    }
}

/// An 8-bit `[H, W, 3 or 4]` array as the engine's image.
fn fill_image(image: &PyReadonlyArrayDyn<'_, u8>, format: &str, dst: &mut Rgb) -> PyResult<()> {
    let shape = image.shape();
    let channels = match format {
        "rgb" | "bgr" => 3,
        "rgba" => 4,
        other => {
            return Err(invalid(format!(
                "image format {other:?}: give \"rgb\", \"bgr\" or \"rgba\""
            )));
        }
    };
    if shape.len() != 3 || shape[2] != channels {
        return Err(invalid(format!(
            "image of shape {shape:?}: a {format} image is [height, width, {channels}] uint8"
        )));
    }
    let bytes = image
        .as_slice()
        .map_err(|_| invalid("the image is not C-contiguous: pass np.ascontiguousarray(image)"))?;
    let (h, w) = (shape[0], shape[1]);
    match format {
        "rgb" => dst.fill_from_u8(bytes, w, h, w * 3, PixelOrder::Rgb),
        "bgr" => dst.fill_from_u8(bytes, w, h, w * 3, PixelOrder::Bgr),
        _ => {
            let packed: Vec<u8> = bytes
                .chunks_exact(4)
                .flat_map(|px| [px[0], px[1], px[2]])
                .collect();
            dst.fill_from_u8(&packed, w, h, w * 3, PixelOrder::Rgb)
        }
    }
    .map_err(engine)
}

fn region(r: Option<(usize, usize, usize, usize)>) -> Option<Roi> {
    r.map(|(x, y, width, height)| Roi {
        x,
        y,
        width,
        height,
    })
}

fn f32_vec(a: &PyReadonlyArrayDyn<'_, f32>, what: &str) -> PyResult<Vec<f32>> {
    a.as_slice()
        .map(<[f32]>::to_vec)
        .map_err(|_| invalid(format!("{what} is not C-contiguous")))
}

fn optional_f32(values: &Option<Vec<f32>>, i: usize) -> Option<f32> {
    values
        .as_ref()
        .and_then(|v| v.get(i))
        .copied()
        .filter(|v| !v.is_nan())
}

#[pymethods]
impl Session {
    /// A session over `model`. The fail-safe bounds default to the engine's
    /// (`Safety`); `deadline_ms` None: no deadline.
    #[new]
    #[pyo3(signature = (model, threads=1, max_detections=64, allow_untrained=false,
        max_window_age=1.0, max_clock_skew=0.05, frame_interval_tolerance=0.25,
        max_distance=1000.0, max_speed=60.0, min_image_side=8, deadline_ms=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        model: &Model,
        threads: usize,
        max_detections: usize,
        allow_untrained: bool,
        max_window_age: f64,
        max_clock_skew: f64,
        frame_interval_tolerance: f64,
        max_distance: f32,
        max_speed: f32,
        min_image_side: usize,
        deadline_ms: Option<f64>,
    ) -> PyResult<Session> {
        if threads == 0 {
            return Err(invalid("threads is 0: a session needs at least one"));
        }
        let deadline = match deadline_ms {
            None => None,
            Some(ms) if ms.is_finite() && ms > 0.0 => Some(Duration::from_secs_f64(ms / 1e3)),
            Some(ms) => return Err(invalid(format!("deadline_ms {ms} is not a positive time"))),
        };
        let safety = Safety {
            max_window_age,
            max_clock_skew,
            frame_interval_tolerance,
            max_distance,
            max_speed,
            min_image_side,
            allow_untrained,
            deadline,
        };
        let robot = match &*model.net {
            Net::Arcp(net) => {
                let predictor = CrossingPredictor::from_shared(Arc::clone(net), threads)
                    .map_err(engine)?
                    .with_safety(safety);
                let tracker = match net.tcnn() {
                    Some(_) => Some(predictor.tracker(max_detections).map_err(engine)?),
                    None => None,
                };
                Some(Robot {
                    predictor,
                    tracker,
                    frame: Vec::new(),
                })
            }
            _ => None,
        };
        Ok(Session {
            inner: Mutex::new(Inner {
                net: Arc::clone(&model.net),
                threads,
                robot,
                pool: None,
                camera: empty_rgb(),
                preprocessed: Vec::new(),
                scratch: Vec::new(),
            }),
        })
    }

    /// Adds a tracker frame at `t` (seconds, increasing): `track_ids [n]`,
    /// `xy [n, 2]` metres, optional `classes [n]` (0 pedestrian, the
    /// default, 1 cyclist, 2 car, 3 other; another code raises), `v [n]`
    /// and `yaw [n]` (NaN: unknown). Returns
    /// `(accepted, over_capacity)`; a refused frame raises and leaves the
    /// window unchanged.
    #[pyo3(signature = (t, track_ids, xy, classes=None, v=None, yaw=None))]
    fn push_frame(
        &self,
        t: f64,
        track_ids: Vec<u64>,
        xy: Vec<[f32; 2]>,
        classes: Option<Vec<u32>>,
        v: Option<Vec<f32>>,
        yaw: Option<Vec<f32>>,
    ) -> PyResult<(usize, usize)> {
        let n = track_ids.len();
        let lengths = [
            Some(xy.len()),
            classes.as_ref().map(Vec::len),
            v.as_ref().map(Vec::len),
            yaw.as_ref().map(Vec::len),
        ];
        if lengths.iter().flatten().any(|&len| len != n) {
            return Err(invalid(format!(
                "track_ids has {n} entries; xy, classes, v and yaw must have as many \
                 (xy {}, classes {:?}, v {:?}, yaw {:?})",
                xy.len(),
                lengths[1],
                lengths[2],
                lengths[3]
            )));
        }
        let mut problems = Vec::new();
        let classes: Vec<AgentClass> = (0..n)
            .map(|i| {
                let code = classes.as_ref().map_or(0, |c| c[i]);
                AgentClass::from_code(code).unwrap_or_else(|e| {
                    problems.push(format!("classes[{i}]: {}", e.problems().join("; ")));
                    AgentClass::Other
                })
            })
            .collect();
        if !problems.is_empty() {
            return Err(invalid(problems.join("\n")));
        }
        let mut inner = self.lock()?;
        let robot = robot(&mut inner)?;
        robot.frame.clear();
        robot.frame.extend((0..n).map(|i| Detection {
            track_id: track_ids[i],
            class: classes[i],
            x: xy[i][0],
            y: xy[i][1],
            v: optional_f32(&v, i),
            yaw: optional_f32(&yaw, i),
        }));
        let tracker = robot.tracker.as_mut().ok_or_else(no_tracker)?;
        let r = tracker.push_frame(t, &robot.frame).map_err(engine)?;
        Ok((r.accepted, r.over_capacity))
    }

    /// Forgets every stored frame.
    fn clear(&self) -> PyResult<()> {
        let mut inner = self.lock()?;
        robot(&mut inner)?
            .tracker
            .as_mut()
            .ok_or_else(no_tracker)?
            .clear();
        Ok(())
    }

    /// The tracker's current window: `data [N_max, T_obs, F]`, `mask
    /// [N_max, T_obs]`, `slots` (track id or None), `frame_times`, `dropped`.
    fn window<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let mut inner = self.lock()?;
        let robot = robot(&mut inner)?;
        let w = robot
            .tracker
            .as_mut()
            .ok_or_else(no_tracker)?
            .window()
            .map_err(engine)?;
        let d = PyDict::new(py);
        d.set_item(
            "data",
            array(py, w.data.clone(), &[w.n_max, w.t_obs, w.features])?,
        )?;
        d.set_item("mask", array(py, w.mask.clone(), &[w.n_max, w.t_obs])?)?;
        d.set_item("slots", w.slots.clone())?;
        d.set_item("frame_times", w.frame_times.clone().into_pyarray(py))?;
        d.set_item("dropped", w.dropped.clone())?;
        Ok(d)
    }

    /// Decides at `now` on the tracker's window and the camera `image`
    /// (`[H, W, 3|4]` uint8 in `format` "rgb", "bgr" or "rgba"; None: the
    /// camera is down), reading the light in `region` `(x, y, width,
    /// height)` of it (None: all). Never raises for its inputs: any problem
    /// is a Don't cross Decision with the reason.
    #[pyo3(signature = (now, image=None, format="rgb", region=None))]
    fn decide(
        &self,
        py: Python<'_>,
        now: f64,
        image: Option<PyReadonlyArrayDyn<'_, u8>>,
        format: &str,
        region: Option<(usize, usize, usize, usize)>,
    ) -> PyResult<Decision> {
        let mut guard = self.lock()?;
        let inner = &mut *guard;
        let camera = match &image {
            Some(img) => fill_image(img, format, &mut inner.camera).map(|()| true),
            None => Ok(false),
        };
        let frame_interval = inner
            .net
            .tcnn()
            .and_then(|t| t.config().frame_interval)
            .map(f64::from);
        let robot = inner.robot.as_mut().ok_or_else(not_arcp)?;
        let camera_image = &inner.camera;
        let roi = region_roi(region);
        let decision = py.detach(|| {
            let mut d = RustDecision::default();
            let (window, labels) = match robot.tracker.as_mut().map(|t| t.window().cloned()) {
                Some(Ok(w)) => {
                    let labels = robot
                        .tracker
                        .as_ref()
                        .map(|t| {
                            t.slot_classes()
                                .iter()
                                .map(|c| c.map_or(ros2::label::UNKNOWN, ros2::agent_label))
                                .collect()
                        })
                        .unwrap_or_default();
                    (Ok(w), labels)
                }
                Some(Err(e)) => (Err(e), Vec::new()),
                None => (Ok(Window::default()), Vec::new()),
            };
            match (camera, window) {
                (Err(e), w) => {
                    fail_safe(&mut d, streetcross::Error::invalid("image", e.to_string()));
                    (d, w.unwrap_or_default(), labels)
                }
                (Ok(_), Err(e)) => {
                    fail_safe(&mut d, e);
                    (d, Window::default(), labels)
                }
                (Ok(has_camera), Ok(w)) => {
                    robot.predictor.decide_into(
                        has_camera.then_some(camera_image),
                        roi,
                        &w,
                        now,
                        &mut d,
                    );
                    (d, w, labels)
                }
            }
        });
        let (decision, window, labels) = decision;
        let time_step = ros2::time_step(&window, frame_interval);
        let classes = inner
            .net
            .attenet()
            .map(|a| a.config().classes.clone())
            .unwrap_or_default();
        Ok(Decision {
            decision,
            window,
            labels,
            time_step,
            classes,
        })
    }

    /// IA-TCNN alone (the model's, or an ARCP's motion stream): `window
    /// [B, N_max, T_obs, F]` (or one scene without B) and `mask`; returns
    /// `mean`, `sigma`, `rho`, `p_valid` (and `quat` for pose models) as
    /// arrays `[B, N_max, T_pred, ...]`.
    fn predict<'py>(
        &self,
        py: Python<'py>,
        window: PyReadonlyArrayDyn<'py, f32>,
        mask: PyReadonlyArrayDyn<'py, f32>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let mut guard = self.lock()?;
        let inner = &mut *guard;
        let net = Arc::clone(&inner.net);
        let tcnn = net
            .tcnn()
            .ok_or_else(|| invalid("the model has no IA-TCNN (motion stream)"))?;
        let c = tcnn.config();
        let shape = window.shape().to_vec();
        let batch = match shape.len() {
            3 => 1,
            4 => shape[0],
            _ => {
                return Err(invalid(format!(
                    "window of shape {shape:?}: give [B, N_max, T_obs, F] or [N_max, T_obs, F]"
                )));
            }
        };
        let (w, m) = (f32_vec(&window, "window")?, f32_vec(&mask, "mask")?);
        inner.pool().map_err(engine)?;
        let pool = inner
            .pool
            .as_ref()
            .ok_or_else(|| invalid("no thread pool"))?;
        let p = py
            .detach(|| -> Result<Prediction, streetcross::Error> {
                let mut ws = tcnn.workspace(batch);
                Ok(tcnn.forward(pool, &w, &m, &mut ws)?.clone())
            })
            .map_err(engine)?;
        let d = PyDict::new(py);
        let (n, t) = (c.n_max, c.t_pred);
        d.set_item("mean", array(py, p.mean, &[batch, n, t, p.mean_dims])?)?;
        d.set_item("sigma", array(py, p.sigma, &[batch, n, t, p.mean_dims])?)?;
        d.set_item("rho", array(py, p.rho, &[batch, n, t])?)?;
        d.set_item("p_valid", array(py, p.p_valid, &[batch, n, t])?)?;
        if !p.quat.is_empty() {
            d.set_item("quat", array(py, p.quat, &[batch, n, t, 2])?)?;
        }
        Ok(d)
    }

    /// AtteNet alone (the model's, or an ARCP's image stream) on `image`
    /// (or its `region`): the class probabilities, in the model's order.
    #[pyo3(signature = (image, format="rgb", region=None))]
    fn classify<'py>(
        &self,
        py: Python<'py>,
        image: PyReadonlyArrayDyn<'py, u8>,
        format: &str,
        region: Option<(usize, usize, usize, usize)>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let mut guard = self.lock()?;
        let inner = &mut *guard;
        let net = Arc::clone(&inner.net);
        let attenet = net
            .attenet()
            .ok_or_else(|| invalid("the model has no AtteNet (image stream)"))?;
        fill_image(&image, format, &mut inner.camera)?;
        inner.pool().map_err(engine)?;
        let Inner {
            pool,
            camera,
            preprocessed,
            scratch,
            ..
        } = inner;
        let pool = pool.as_ref().ok_or_else(|| invalid("no thread pool"))?;
        let roi = region_roi(region);
        let probs = py
            .detach(|| -> Result<Vec<f32>, streetcross::Error> {
                preprocess(attenet, camera, roi, preprocessed, scratch)?;
                let mut ws = attenet.workspace(1);
                Ok(attenet.forward(pool, preprocessed, &mut ws)?.probs.clone())
            })
            .map_err(engine)?;
        Ok(probs.into_pyarray(py))
    }

    /// ARCP alone, without the fail-safe checks: P(cross) for one scene
    /// (`window [N_max, T_obs, F]` and `mask`, None without a motion
    /// stream; `image`, None without an image stream).
    #[pyo3(signature = (window=None, mask=None, image=None, format="rgb", region=None))]
    fn arcp(
        &self,
        py: Python<'_>,
        window: Option<PyReadonlyArrayDyn<'_, f32>>,
        mask: Option<PyReadonlyArrayDyn<'_, f32>>,
        image: Option<PyReadonlyArrayDyn<'_, u8>>,
        format: &str,
        region: Option<(usize, usize, usize, usize)>,
    ) -> PyResult<f32> {
        let mut guard = self.lock()?;
        let inner = &mut *guard;
        let net = Arc::clone(&inner.net);
        let Net::Arcp(arcp) = &*net else {
            return Err(invalid("the model is not ARCP"));
        };
        let w = window.as_ref().map(|a| f32_vec(a, "window")).transpose()?;
        let m = mask.as_ref().map(|a| f32_vec(a, "mask")).transpose()?;
        if arcp.tcnn().is_some() && (w.is_none() || m.is_none()) {
            return Err(invalid(
                "the model has a motion stream: give window and mask",
            ));
        }
        match (&image, arcp.attenet()) {
            (Some(img), Some(_)) => fill_image(img, format, &mut inner.camera)?,
            (None, Some(_)) => return Err(invalid("the model has an image stream: give an image")),
            _ => {}
        }
        inner.pool().map_err(engine)?;
        let Inner {
            pool,
            camera,
            preprocessed,
            scratch,
            ..
        } = inner;
        let pool = pool.as_ref().ok_or_else(|| invalid("no thread pool"))?;
        let roi = region_roi(region);
        py.detach(|| -> Result<f32, streetcross::Error> {
            if let Some(a) = arcp.attenet() {
                preprocess(a, camera, roi, preprocessed, scratch)?;
            }
            let mut ws = arcp.workspace(1);
            let inputs = ArcpInputs {
                window: arcp.tcnn().and(w.as_deref()),
                mask: arcp.tcnn().and(m.as_deref()),
                image: arcp.attenet().map(|_| preprocessed.as_slice()),
            };
            Ok(arcp.forward(pool, inputs, &mut ws)?.p_cross[0])
        })
        .map_err(engine)
    }
}

fn region_roi(r: Option<(usize, usize, usize, usize)>) -> Option<Roi> {
    region(r)
}

fn preprocess(
    net: &Attenet,
    camera: &Rgb,
    roi: Option<Roi>,
    out: &mut Vec<f32>,
    scratch: &mut Vec<f32>,
) -> Result<(), streetcross::Error> {
    let pre = net.config().preprocess();
    out.resize(pre.size * pre.size * 3, 0.0);
    match roi {
        Some(r) => pre.apply_region(camera, r, out, scratch),
        None => pre.apply(camera, out, scratch),
    }
}

fn fail_safe(d: &mut RustDecision, e: streetcross::Error) {
    *d = RustDecision {
        verdict: Verdict::DontCross {
            reason: Reason::Error(Arc::new(e)),
        },
        ..RustDecision::default()
    };
}

fn not_arcp() -> PyErr {
    invalid("the session's model is not ARCP: the crossing decision and its tracker need one")
}

fn no_tracker() -> PyErr {
    invalid("the model has no motion stream: there is no tracker")
}

fn robot(inner: &mut Inner) -> PyResult<&mut Robot> {
    inner.robot.as_mut().ok_or_else(not_arcp)
}

fn array<'py>(
    py: Python<'py>,
    data: Vec<f32>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    data.into_pyarray(py).reshape(shape.to_vec())
}

/// One crossing decision, with what it was made on.
#[pyclass(frozen, module = "streetcross")]
struct Decision {
    decision: RustDecision,
    window: Window,
    labels: Vec<u8>,
    time_step: Option<f64>,
    classes: Vec<String>,
}

fn reason_code(r: &Reason) -> &'static str {
    match r {
        Reason::BelowThreshold { .. } => "below_threshold",
        Reason::MissingImage => "missing_image",
        Reason::EmptyWindow => "empty_window",
        Reason::StaleWindow { .. } => "stale_window",
        Reason::NonFiniteOutput => "non_finite_output",
        Reason::Error(_) => "error",
        Reason::Panicked => "panicked",
        Reason::TooManyAgents { .. } => "too_many_agents",
        Reason::FrameSpacing { .. } => "frame_spacing",
        Reason::ImplausiblePosition { .. } => "implausible_position",
        Reason::ImplausibleSpeed { .. } => "implausible_speed",
        Reason::ImageTooSmall { .. } => "image_too_small",
        Reason::UntrainedModel { .. } => "untrained_model",
        Reason::DeadlineMissed { .. } => "deadline_missed",
    }
}

#[pymethods]
impl Decision {
    /// True only for Cross.
    #[getter]
    fn cross(&self) -> bool {
        self.decision.cross()
    }

    /// "Cross" or "DontCross".
    #[getter]
    fn verdict(&self) -> &'static str {
        if self.decision.cross() {
            "Cross"
        } else {
            "DontCross"
        }
    }

    /// The network's P(cross), when a model ran and gave a finite one.
    #[getter]
    fn p_cross(&self) -> Option<f32> {
        self.decision.p_cross()
    }

    /// The verdict as text: the reason of a Don't cross, with its figures.
    #[getter]
    fn reason(&self) -> String {
        self.decision.verdict.to_string()
    }

    /// The reason's kind ("below_threshold", "missing_image", ...), None for
    /// Cross.
    #[getter]
    fn reason_code(&self) -> Option<&'static str> {
        self.decision.verdict.reason().map(reason_code)
    }

    /// "full", "motion_only" or "not_run".
    #[getter]
    fn mode(&self) -> &'static str {
        match self.decision.mode {
            Mode::Full => "full",
            Mode::MotionOnly => "motion_only",
            Mode::NotRun => "not_run",
        }
    }

    /// `{"state", "class", "probs"}` when the image stream ran, else None.
    #[getter]
    fn light<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(l) = &self.decision.light else {
            return Ok(None);
        };
        let d = PyDict::new(py);
        let state = match l.state {
            LightState::Other(i) => self
                .classes
                .get(i)
                .cloned()
                .unwrap_or_else(|| l.state.to_string()),
            s => s.to_string(),
        };
        d.set_item("state", state)?;
        d.set_item("class", l.class)?;
        d.set_item("probs", l.probs.clone().into_pyarray(py))?;
        Ok(Some(d))
    }

    /// `{"mean", "sigma", "rho", "p_valid"[, "quat"]}` arrays `[N_max,
    /// T_pred, ...]` when the motion stream ran, else None.
    #[getter]
    fn trajectories<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(p) = &self.decision.trajectories else {
            return Ok(None);
        };
        let d = PyDict::new(py);
        let (n, t) = (p.n_max, p.t_pred);
        d.set_item("mean", array(py, p.mean.clone(), &[n, t, p.mean_dims])?)?;
        d.set_item("sigma", array(py, p.sigma.clone(), &[n, t, p.mean_dims])?)?;
        d.set_item("rho", array(py, p.rho.clone(), &[n, t])?)?;
        d.set_item("p_valid", array(py, p.p_valid.clone(), &[n, t])?)?;
        if !p.quat.is_empty() {
            d.set_item("quat", array(py, p.quat.clone(), &[n, t, 2])?)?;
        }
        Ok(Some(d))
    }

    /// Track id in each slot of the window decided on (None: empty).
    #[getter]
    fn slots(&self) -> Vec<Option<u64>> {
        self.window.slots.clone()
    }

    /// Agents that found no slot.
    #[getter]
    fn dropped_agents(&self) -> Vec<u64> {
        self.decision.dropped_agents.clone()
    }

    /// Milliseconds per stage: preprocess, motion, image, fusion, total.
    #[getter]
    fn timings_ms<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let t = &self.decision.timings;
        let d = PyDict::new(py);
        for (k, v) in [
            ("preprocess", t.preprocess),
            ("motion", t.motion),
            ("image", t.image),
            ("fusion", t.fusion),
            ("total", t.total),
        ] {
            d.set_item(k, v.as_secs_f64() * 1e3)?;
        }
        Ok(d)
    }

    /// The trajectories as `autoware_perception_msgs/PredictedObjects`
    /// objects: dicts with the message's field names (see docs/ros2.md);
    /// each path also has `covariance [T_pred, 6, 6]` and `p_valid`.
    fn ros2_predicted_objects<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let list = PyList::empty(py);
        let Some(p) = &self.decision.trajectories else {
            return Ok(list);
        };
        let step = self
            .time_step
            .ok_or_else(|| invalid("the window has fewer than two frames: no time step"))?;
        let objects =
            ros2::predicted_objects(p, &self.window, &self.labels, step).map_err(engine)?;
        for o in objects {
            let pose = |p: &ros2::Pose| -> PyResult<Bound<'py, PyDict>> {
                let d = PyDict::new(py);
                d.set_item("position", (p.x, p.y, p.z))?;
                d.set_item("orientation", (p.qx, p.qy, p.qz, p.qw))?;
                Ok(d)
            };
            let obj = PyDict::new(py);
            obj.set_item("object_id", o.object_id.to_vec())?;
            obj.set_item("track_id", o.track_id)?;
            obj.set_item("existence_probability", o.existence_probability)?;
            let class = PyDict::new(py);
            class.set_item("label", o.label)?;
            class.set_item("probability", 1.0f32)?;
            obj.set_item("classification", vec![class])?;
            let initial = PyDict::new(py);
            initial.set_item("pose", pose(&o.initial_pose)?)?;
            initial.set_item("covariance", o.initial_covariance.to_vec())?;
            let paths = PyList::empty(py);
            for path in &o.predicted_paths {
                let d = PyDict::new(py);
                let poses: PyResult<Vec<_>> = path.path.iter().map(pose).collect();
                d.set_item("path", poses?)?;
                d.set_item("time_step", (path.time_step.sec, path.time_step.nanosec))?;
                d.set_item("confidence", path.confidence)?;
                let cov: Vec<f64> = path.covariance.iter().flatten().copied().collect();
                d.set_item("covariance", array64(py, cov, &[path.path.len(), 6, 6])?)?;
                d.set_item("p_valid", path.p_valid.clone().into_pyarray(py))?;
                paths.append(d)?;
            }
            let kinematics = PyDict::new(py);
            kinematics.set_item("initial_pose_with_covariance", initial)?;
            kinematics.set_item("predicted_paths", paths)?;
            obj.set_item("kinematics", kinematics)?;
            list.append(obj)?;
        }
        Ok(list)
    }

    /// The light reading as `TrafficLightGroup.elements`: dicts `{color,
    /// shape, status, confidence}` (empty when no image was read).
    fn ros2_traffic_light_elements<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let list = PyList::empty(py);
        if let Some(l) = &self.decision.light {
            for e in ros2::traffic_light_elements(l) {
                let d = PyDict::new(py);
                d.set_item("color", e.color)?;
                d.set_item("shape", e.shape)?;
                d.set_item("status", e.status)?;
                d.set_item("confidence", e.confidence)?;
                list.append(d)?;
            }
        }
        Ok(list)
    }

    fn __repr__(&self) -> String {
        format!(
            "<streetcross.Decision {}: {}>",
            self.verdict(),
            self.reason()
        )
    }
}

fn array64<'py>(
    py: Python<'py>,
    data: Vec<f64>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    data.into_pyarray(py).reshape(shape.to_vec())
}

/// Decodes a JPEG or PNG file into a `[H, W, 3]` uint8 RGB array (the
/// engine's decoder: what `streetcross classify` and `decide` read).
#[pyfunction]
fn read_image<'py>(
    py: Python<'py>,
    path: std::path::PathBuf,
) -> PyResult<Bound<'py, PyArrayDyn<u8>>> {
    let img = py.detach(|| decode_file(&path)).map_err(engine)?;
    let bytes: Vec<u8> = img
        .data
        .iter()
        .map(|&v| v.round().clamp(0.0, 255.0) as u8)
        .collect();
    bytes
        .into_pyarray(py)
        .reshape(vec![img.height, img.width, 3])
}

/// The package's version.
#[pyfunction]
fn version() -> &'static str {
    env!("CARGO_PKG_VERSION")
}

/// The C API's ABI version this engine matches.
#[pyfunction]
fn abi_version() -> u32 {
    1
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Model>()?;
    m.add_class::<Session>()?;
    m.add_class::<Decision>()?;
    m.add("StreetcrossError", m.py().get_type::<StreetcrossError>())?;
    m.add_function(wrap_pyfunction!(read_image, m)?)?;
    m.add_function(wrap_pyfunction!(version, m)?)?;
    m.add_function(wrap_pyfunction!(abi_version, m)?)?;
    Ok(())
}
