//! The probabilistic evaluation and the baselines of record
//! (`streetcross::eval::prob`, `streetcross::nets::baselines`): the sampler
//! and calibration on synthetic Gaussians, NLL on a hand-computed value,
//! `cv-k` with k = 1 against `cv`, `cv-gauss`'s fitted `a` against the
//! closed form, frame-step invariance, TrajNet++ files and their errors,
//! and the command's new columns and fields.
//!
//! Tests that need the project's shared data (`../shared/data`: the ETH/UCY
//! training splits, L-CAS, DUT) print a message and pass without it.

use std::path::{Path, PathBuf};

mod common;

use common::{streetcross, text};
use streetcross::Isa;
use streetcross::eval::datasets::{
    self, Dataset, LCAS_FILE, Split, TrajnetOptions, evaluate_dataset_windows, lcas_windows,
    read_trajnet_windows, trajnet_windows,
};
use streetcross::eval::eth_ucy::{
    self, FRAME_DT, MIN_SCORED, T_PRED, evaluate_windows, fit_cv, load_scene, read_scene_file,
    windows,
};
use streetcross::eval::prob::{Forecast, Gaussian2, ProbSums, SAMPLES, agent_stream, best_of};
use streetcross::eval::trajectory::{
    self, Evaluated, Model, TrajectoryResult, TrajectoryWindow, agent_errors,
};
use streetcross::io::tracks::{
    SOCIAL_GAN_FPS, most_common_step, parse_social_gan, parse_trajnet, read_social_gan,
};
use streetcross::nets::baselines::{ConstantVelocity, CvGauss, CvS};
use streetcross::nets::ia_tcnn::IaTcnn;
use streetcross::random::SplitMix64;
use streetcross::scene::window::WindowBuilder;
use streetcross::scene::{AgentClass, Detection, Profile, TimedDetection};

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data/eth_ucy")
}

/// `../shared/data`, or `None` after saying that `what` is missing.
fn shared(what: &str) -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    if dir.join(what).exists() {
        Some(dir)
    } else {
        println!("skipping: {what} not found under {}", dir.display());
        None
    }
}

fn cv() -> ConstantVelocity {
    ConstantVelocity::new(T_PRED, FRAME_DT).unwrap()
}

fn example_net() -> IaTcnn {
    IaTcnn::load(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/example/ia_tcnn_xy_eth.safetensors"),
        Isa::selected().unwrap(),
    )
    .unwrap()
}

/// A fresh temporary folder for one test.
fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("streetcross_prob_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `cond` with the values in the message.
fn near(got: f64, want: f64, tol: f64) -> bool {
    (got - want).abs() <= tol
}

// ---------------------------------------------------------------- sampling

#[test]
fn gaussian_samples_have_the_covariance_and_the_calibrated_shares() {
    let g = Gaussian2 {
        mean: [1.0, -2.0],
        sigma: [0.5, 1.5],
        rho: 0.6,
    };
    let mut rng = SplitMix64::new(7);
    let n = 60_000;
    let (mut mx, mut my, mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut in1, mut in2) = (0usize, 0usize);
    for _ in 0..n {
        let p = g.sample(rng.normal_pair());
        let (dx, dy) = (p[0] - g.mean[0], p[1] - g.mean[1]);
        mx += dx;
        my += dy;
        sxx += dx * dx;
        syy += dy * dy;
        sxy += dx * dy;
        let m2 = g.mahalanobis_sq(p);
        in1 += usize::from(m2 <= 1.0);
        in2 += usize::from(m2 <= 4.0);
    }
    let n = n as f64;
    assert!(near(mx / n, 0.0, 0.01) && near(my / n, 0.0, 0.03), "mean");
    assert!(near(sxx / n, 0.25, 0.01), "var x {}", sxx / n);
    assert!(near(syy / n, 2.25, 0.06), "var y {}", syy / n);
    assert!(near(sxy / n, 0.6 * 0.5 * 1.5, 0.02), "cov {}", sxy / n);
    // Chi-square with 2 degrees of freedom: 1 - exp(-r^2 / 2).
    let (p1, p2) = (in1 as f64 / n, in2 as f64 / n);
    assert!(
        near(p1, 1.0 - (-0.5f64).exp(), 0.01),
        "within 1 sigma: {p1}"
    );
    assert!(
        near(p2, 1.0 - (-2.0f64).exp(), 0.01),
        "within 2 sigma: {p2}"
    );
}

#[test]
fn a_calibrated_forecast_scores_39_and_86_percent_and_the_expected_nll() {
    // 3,000 agents of 12 steps; each truth drawn from the forecast itself
    // (with an independent stream), so the forecast is calibrated.
    let mut truth_rng = SplitMix64::new(12_345);
    let mut sums = ProbSums::default();
    let (mut ade_sum, mut expected_nll) = (0.0, 0.0);
    let agents: u64 = 3_000;
    for i in 0..agents {
        let mean: Vec<[f32; 2]> = (1..=T_PRED).map(|k| [0.4 * k as f32, 1.0]).collect();
        let sigma: Vec<[f32; 2]> = (1..=T_PRED)
            .map(|k| [0.05 * k as f32, 0.1 * k as f32])
            .collect();
        let rho = vec![-0.3f32; T_PRED];
        let truth: Vec<[f32; 2]> = (0..T_PRED)
            .map(|t| {
                let g = Gaussian2::new(mean[t], sigma[t], rho[t]);
                let p = g.sample(truth_rng.normal_pair());
                // E[-log N] = log(2 pi) + log(sx sy sqrt(1 - rho^2)) + 1.
                expected_nll += std::f64::consts::TAU.ln()
                    + (g.sigma[0] * g.sigma[1] * (1.0 - g.rho * g.rho).sqrt()).ln()
                    + 1.0;
                [p[0] as f32, p[1] as f32]
            })
            .collect();
        ade_sum += agent_errors(&mean, &truth).0;
        let forecast = Forecast::Gaussian {
            sigma: &sigma,
            rho: &rho,
        };
        sums.add(&mean, &truth, forecast, &mut agent_stream(i, 0));
    }
    let m = sums.metrics();
    let steps = (agents * T_PRED as u64) as f64;
    let (c1, c2) = (m.calib_1sigma.unwrap(), m.calib_2sigma.unwrap());
    assert!(near(c1, 0.3935, 0.012), "calib 1 sigma {c1}");
    assert!(near(c2, 0.8647, 0.008), "calib 2 sigma {c2}");
    let nll = m.nll.unwrap();
    assert!(near(nll, expected_nll / steps, 0.03), "nll {nll}");
    // The best of 20 draws beats the mean on average.
    let (min_ade, min_fde) = (m.min_ade_20.unwrap(), m.min_fde_20.unwrap());
    assert!(min_ade < ade_sum / agents as f64, "{min_ade}");
    assert!(min_fde > 0.0 && min_fde.is_finite());
    assert_eq!(sums.sampled, agents as usize);
}

#[test]
fn zero_covariance_samples_are_the_mean() {
    let mean: Vec<[f32; 2]> = (1..=T_PRED).map(|k| [0.3 * k as f32, -0.1]).collect();
    let truth: Vec<[f32; 2]> = (1..=T_PRED)
        .map(|k| [0.35 * k as f32, 0.05 * k as f32])
        .collect();
    let zero = vec![[0.0f32; 2]; T_PRED];
    let rho = vec![0.0f32; T_PRED];
    let mut sums = ProbSums::default();
    let f = Forecast::Gaussian {
        sigma: &zero,
        rho: &rho,
    };
    sums.add(&mean, &truth, f, &mut agent_stream(0, 1));
    let (ade, fde, _) = agent_errors(&mean, &truth);
    let m = sums.metrics();
    assert!(near(m.min_ade_20.unwrap(), ade, 1e-12), "{m:?} vs {ade}");
    assert!(near(m.min_fde_20.unwrap(), fde, 1e-12), "{m:?} vs {fde}");

    // best_of: the minimum over samples, ADE and FDE taken separately.
    let truth = [[0.0f32, 0.0], [0.0, 0.0]];
    let (a, f) = best_of(3, &truth, |j, out| {
        // Sample 0: ADE 1.75, FDE 3. Sample 1: ADE 2, FDE 2. Sample 2: 5, 5.
        let paths = [
            [[0.5, 0.0], [3.0, 0.0]],
            [[2.0, 0.0], [2.0, 0.0]],
            [[5.0, 0.0], [5.0, 0.0]],
        ];
        out.copy_from_slice(&paths[j]);
    });
    assert_eq!((a, f), (1.75, 2.0));
    // A point forecast adds nothing.
    let mut sums = ProbSums::default();
    sums.add(&mean[..2], &truth, Forecast::Point, &mut agent_stream(0, 0));
    assert_eq!(sums.metrics(), Default::default());
}

#[test]
fn nll_matches_a_hand_computed_value() {
    // Mean 0, sigma (1, 2), rho 0.5, truth (1, 1): z = (1, 0.5),
    // m^2 = (1 - 2 * 0.5 * 1 * 0.5 + 0.25) / 0.75 = 1,
    // nll = log(2 pi) + log(1 * 2) + 0.5 log(0.75) + 0.5.
    let g = Gaussian2::new([0.0, 0.0], [1.0, 2.0], 0.5);
    assert!(near(g.mahalanobis_sq([1.0, 1.0]), 1.0, 1e-15));
    let want = 1.837_877_066_409_345_3 + std::f64::consts::LN_2 + 0.5 * 0.75f64.ln() + 0.5;
    assert!(near(want, 2.887_183_210_743_4, 1e-12), "{want}");
    assert!(
        near(g.nll([1.0, 1.0]), want, 1e-12),
        "{}",
        g.nll([1.0, 1.0])
    );
    // At the mean of a unit Gaussian: log(2 pi).
    let unit = Gaussian2::new([3.0, 4.0], [1.0, 1.0], 0.0);
    assert!(near(
        unit.nll([3.0, 4.0]),
        std::f64::consts::TAU.ln(),
        1e-15
    ));

    // Through ProbSums: the mean over steps, and both calibration shares.
    let mean = [[0.0f32, 0.0], [3.0, 4.0]];
    let truth = [[1.0f32, 1.0], [3.0, 4.0]];
    let sigma = [[1.0f32, 2.0], [1.0, 1.0]];
    let rho = [0.5f32, 0.0];
    let mut sums = ProbSums::default();
    let f = Forecast::Gaussian {
        sigma: &sigma,
        rho: &rho,
    };
    sums.add(&mean, &truth, f, &mut agent_stream(0, 0));
    let m = sums.metrics();
    let nll = (want + std::f64::consts::TAU.ln()) / 2.0;
    assert!(near(m.nll.unwrap(), nll, 1e-12), "{m:?}");
    // m^2 = 1 is within 1 sigma (<=), m^2 = 0 too.
    assert_eq!((m.calib_1sigma, m.calib_2sigma), (Some(1.0), Some(1.0)));
}

#[test]
fn random_streams_are_fixed_and_per_agent() {
    let mut a = agent_stream(3, 17);
    let mut b = agent_stream(3, 17);
    let draws: Vec<u64> = (0..5).map(|_| a.next_u64()).collect();
    assert_eq!(draws, (0..5).map(|_| b.next_u64()).collect::<Vec<_>>());
    assert_ne!(agent_stream(3, 18).next_u64(), draws[0]);
    assert_ne!(agent_stream(4, 17).next_u64(), draws[0]);
    // The documented generator: SplitMix64 of seed 0 starts with this value.
    assert_eq!(SplitMix64::new(0).next_u64(), 0xE220_A839_7B1D_CDAF);
    for _ in 0..1000 {
        let u = a.uniform_open0();
        assert!(u > 0.0 && u <= 1.0);
    }
    assert_eq!(SAMPLES, 20);
}

// ------------------------------------------------------------- baselines

fn track(
    id: u64,
    xy: impl Fn(usize) -> (f32, f32),
    frames: std::ops::Range<usize>,
) -> Vec<TimedDetection> {
    frames
        .map(|f| {
            let (x, y) = xy(f);
            TimedDetection {
                t: f as f64 * 0.4,
                detection: Detection {
                    track_id: id,
                    class: AgentClass::Pedestrian,
                    x,
                    y,
                    v: None,
                    yaw: None,
                },
            }
        })
        .collect()
}

#[test]
fn cv_k_averages_the_last_k_displacements() {
    // Track 1 accelerates (x = 0.1 f^2, frames 0..8); track 2 is seen in
    // frames 5, 6, 7 only.
    let mut dets = track(1, |f| (0.1 * (f * f) as f32, 0.0), 0..8);
    dets.extend(track(2, |f| (0.0, f as f32), 5..8));
    let times: Vec<f64> = (0..8).map(|f| f as f64 * 0.4).collect();
    let window = WindowBuilder::new(2, 8, Profile::Xy)
        .unwrap()
        .build(&dets, &times)
        .unwrap();
    let x = |f: usize| 0.1 * (f * f) as f32;
    for k in 1..=7 {
        let p = cv().with_velocity_steps(k).unwrap();
        let mut out = p.output(2, Profile::Xy);
        p.predict(&window, &mut out).unwrap();
        // Slot 0 is track 1: v = (x7 - x(7-k)) / (0.4 k).
        let v = (x(7) - x(7 - k)) / (0.4 * k as f32);
        let want = x(7) + v * 0.4;
        assert!(
            (out.mean[0] - want).abs() < 1e-4,
            "k {k}: {} vs {want}",
            out.mean[0]
        );
        // Slot 1 has two displacements: k >= 2 uses both (2.5 m/s either way).
        let o = 12 * 2;
        assert!((out.mean[o + 1] - (7.0 + 2.5 * 0.4)).abs() < 1e-4, "k {k}");
    }
    // k = 1 is CV, bit for bit; k = 0 is refused.
    let mut a = cv().output(2, Profile::Xy);
    let mut b = cv().output(2, Profile::Xy);
    cv().predict(&window, &mut a).unwrap();
    cv().with_velocity_steps(1)
        .unwrap()
        .predict(&window, &mut b)
        .unwrap();
    assert_eq!(a, b);
    assert!(cv().with_velocity_steps(0).is_err());
}

#[test]
fn cv_k_with_k_1_equals_cv_on_every_scene() {
    let k1 = Model::CvK(cv().with_velocity_steps(1).unwrap());
    for scene in eth_ucy::SCENES {
        let w = eth_ucy::scene_windows(&data_dir(), scene).unwrap();
        let a = evaluate_windows(scene, &w, Model::Cv(cv()), 1, |_, _| {}).unwrap();
        let b = evaluate_windows(scene, &w, k1, 1, |_, _| {}).unwrap();
        assert_eq!(
            (a.ade, a.fde, a.ade_sq),
            (b.ade, b.fde, b.ade_sq),
            "{scene}"
        );
        assert_eq!((b.model.as_str(), b.cv_k), ("cv-k", Some(1)));
        assert_eq!(a.prob, Default::default(), "cv is a point forecast");
    }
    let Some(dir) = shared(LCAS_FILE) else { return };
    let p = Dataset::Lcas.protocol();
    let lcv = ConstantVelocity::new(p.t_pred, p.dt as f32).unwrap();
    let w = datasets::dataset_windows(Dataset::Lcas, &dir, Split::Test).unwrap();
    let run = |m| evaluate_dataset_windows(Dataset::Lcas, Split::Test, &w, m, 1, |_, _| {});
    let a = run(Model::Cv(lcv)).unwrap();
    let b = run(Model::CvK(lcv.with_velocity_steps(1).unwrap())).unwrap();
    assert_eq!((a.ade, a.fde), (b.ade, b.fde));
}

/// A Social-GAN table of 20 frames (ids step 10): track 1 walks along x at
/// 1 m/s all along, track 2 along y for the 8 observed frames and then
/// stands still; track 3 zigzags (`y = 0.1 (-1)^f`) while walking along x.
fn synthetic_scene(with_zigzag: bool) -> String {
    let mut text = String::new();
    for f in 0..20usize {
        text.push_str(&format!("{}\t1\t{}\t0\n", f * 10, 0.4 * f as f32));
        text.push_str(&format!("{}\t2\t10\t{}\n", f * 10, 0.4 * f.min(7) as f32));
        if with_zigzag {
            let y = if f % 2 == 0 { 0.1 } else { -0.1 };
            text.push_str(&format!("{}\t3\t{}\t{y}\n", f * 10, 0.4 * f as f32));
        }
    }
    text
}

#[test]
fn cv_gauss_a_is_the_closed_form_maximum_likelihood() {
    // Track 1: CV is exact. Track 2: CV's error at step k is 0.4 k, so
    // d^2 / (2 k^2) = 0.08 at each of its 12 steps and 0 for track 1:
    // a^2 = (12 * 0.08) / 24 = 0.04, a = 0.2.
    let table = parse_social_gan(&synthetic_scene(false), "s.txt", SOCIAL_GAN_FPS).unwrap();
    let w = windows(&table);
    assert_eq!(w.len(), 1);
    let fit = fit_cv(&w, "synthetic").unwrap();
    let a = fit.sigma_a.unwrap();
    assert!(near(a, 0.2, 1e-5), "{a}");
    assert_eq!((fit.windows, fit.agents), (1, 2));
    // Every k predicts the same here (steady observed walks): ties go to 1.
    assert_eq!(fit.k, 1);
    assert_eq!(fit.ade_by_k.len(), trajectory::CV_K_MAX);
    // The same through the closed form itself.
    let errors = (1..=12).flat_map(|k| [(0.0, k), (0.16 * (k * k) as f64, k)]);
    assert!(near(CvGauss::fit_a(errors).unwrap(), 0.2, 1e-12));
    assert_eq!(CvGauss::fit_a([]), None);
    assert_eq!(CvGauss::fit_a([(0.0, 1)]), None, "all-zero errors");
    assert!(CvGauss::new(cv(), 0.0).is_err());

    // The zigzag walker: k = 1 follows every wiggle, k = 2 (and 4, 6) cancel
    // them; the smaller of the tied best wins.
    let table = parse_social_gan(&synthetic_scene(true), "z.txt", SOCIAL_GAN_FPS).unwrap();
    let fit = fit_cv(&windows(&table), "zigzag").unwrap();
    assert_eq!(fit.k, 2, "{:?}", fit.ade_by_k);
    assert!(fit.ade_by_k[1] < fit.ade_by_k[0] && fit.ade_by_k[1] < fit.ade_by_k[2]);
}

#[test]
fn cv_gauss_a_maximises_the_training_likelihood() {
    let Some(dir) = shared("eth_ucy/eth/train") else {
        return;
    };
    let train = load_scene(&dir.join("eth_ucy"), "eth", "train", None, MIN_SCORED).unwrap();
    assert_eq!(
        train.windows.len(),
        2_785,
        "the data README's eth train count"
    );
    let fit = fit_cv(&train.windows, "eth/train").unwrap();
    let nll = |a: f64| {
        let m = Model::CvGauss(CvGauss::new(cv(), a as f32).unwrap());
        let r = evaluate_windows("eth/train", &train.windows, m, 1, |_, _| {}).unwrap();
        r.prob.nll.unwrap()
    };
    let a = fit.sigma_a.unwrap();
    let best = nll(a);
    assert!(best < nll(0.97 * a), "a {a}");
    assert!(best < nll(1.03 * a), "a {a}");
}

#[test]
fn cv_s_turns_the_cv_path_about_the_last_position() {
    let s = CvS::new(cv());
    assert_eq!(s.angle_sigma_deg, 25.0);
    let mean = [[2.0f32, 1.0], [3.0, 1.0]];
    let mut out = [[0.0f64; 2]; 2];
    // z = 90 / 25 standard deviations: a quarter turn about (1, 1).
    s.sample([1.0, 1.0], &mean, 90.0 / 25.0, &mut out);
    assert!(
        near(out[0][0], 1.0, 1e-6) && near(out[0][1], 2.0, 1e-6),
        "{out:?}"
    );
    assert!(
        near(out[1][0], 1.0, 1e-6) && near(out[1][1], 3.0, 1e-6),
        "{out:?}"
    );
}

#[test]
fn baselines_on_eth_give_finite_figures_and_best_of_20_beats_the_mean() {
    let w = eth_ucy::scene_windows(&data_dir(), "eth").unwrap();
    let gauss = Model::CvGauss(CvGauss::new(cv(), 0.07).unwrap());
    let turned = Model::CvS(CvS::new(cv()));
    let base = evaluate_windows("eth", &w, Model::Cv(cv()), 1, |_, _| {}).unwrap();
    for m in [gauss, turned] {
        let r = evaluate_windows("eth", &w, m, 1, |_, _| {}).unwrap();
        // The means are CV's.
        assert_eq!((r.ade, r.fde), (base.ade, base.fde), "{}", r.model);
        let (a, f) = (r.prob.min_ade_20.unwrap(), r.prob.min_fde_20.unwrap());
        assert!(a < r.ade && f < r.fde && a > 0.0, "{}: {a} {f}", r.model);
        let gaussian = matches!(m, Model::CvGauss(_));
        assert_eq!(r.prob.nll.is_some(), gaussian);
        assert_eq!(r.prob.calib_1sigma.is_some(), gaussian);
        if let (Some(c1), Some(c2)) = (r.prob.calib_1sigma, r.prob.calib_2sigma) {
            assert!(0.0 < c1 && c1 < c2 && c2 <= 1.0);
        }
    }
}

#[test]
fn ia_tcnn_figures_do_not_depend_on_the_thread_count() {
    let net = example_net();
    let w = eth_ucy::scene_windows(&data_dir(), "eth").unwrap();
    let one = evaluate_windows("eth", &w, Model::IaTcnn(&net), 1, |_, _| {}).unwrap();
    let two = evaluate_windows("eth", &w, Model::IaTcnn(&net), 2, |_, _| {}).unwrap();
    assert_eq!(one, two);
    let m = one.prob;
    assert!(m.nll.is_some_and(f64::is_finite), "{m:?}");
    assert!(m.min_ade_20.unwrap() <= one.ade);
}

// ------------------------------------------------------------ frame step

/// `biwi_eth.txt` with every frame id multiplied by `num / den`, written to
/// `<root>/eth/test/`.
fn scaled_eth(root: &Path, num: u64, den: u64) {
    let src = data_dir().join("eth/test/biwi_eth.txt");
    let text = std::fs::read_to_string(src).unwrap();
    let mut out = String::new();
    for line in text.lines() {
        let mut f = line.split('\t');
        let frame: u64 = f.next().unwrap().parse().unwrap();
        assert_eq!(frame * num % den, 0);
        out.push_str(&format!("{}", frame * num / den));
        for rest in f {
            out.push('\t');
            out.push_str(rest);
        }
        out.push('\n');
    }
    let dir = root.join("eth/test");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("biwi_eth.txt"), out).unwrap();
}

#[test]
fn frame_ids_stepping_by_5_give_what_ids_doubled_give() {
    let root = temp_dir("step");
    let (half, double) = (root.join("half"), root.join("double"));
    scaled_eth(&half, 1, 2); // ids step by 5
    scaled_eth(&double, 2, 1); // ids step by 20
    let h = load_scene(&half, "eth", "test", None, MIN_SCORED).unwrap();
    let d = load_scene(&double, "eth", "test", None, MIN_SCORED).unwrap();
    let orig = load_scene(&data_dir(), "eth", "test", None, MIN_SCORED).unwrap();
    assert_eq!(
        (h.frame_step(), d.frame_step(), orig.frame_step()),
        (Some(5), Some(20), Some(10))
    );
    // Same windows, times included: frame / step * 0.4 s.
    assert_eq!(h.windows.len(), 70);
    assert_eq!(h.windows, d.windows);
    assert_eq!(h.windows, orig.windows);

    let net = example_net();
    let models = [
        Model::Cv(cv()),
        Model::CvK(cv().with_velocity_steps(3).unwrap()),
        Model::CvGauss(CvGauss::new(cv(), 0.07).unwrap()),
        Model::CvS(CvS::new(cv())),
        Model::IaTcnn(&net),
    ];
    let run = |dir: &Path, m| -> TrajectoryResult {
        let mut r = eth_ucy::evaluate("eth", dir, m, 1, |_, _| {}).unwrap();
        r.frame_step = None;
        r
    };
    for m in models {
        let (a, b, c) = (run(&half, m), run(&double, m), run(&data_dir(), m));
        assert_eq!(a, b, "{}", m.name());
        assert_eq!(a, c, "{}", m.name());
    }
    // The fixed 25 frames per second of the plain reader would make CV twice
    // as fast on the step-5 file.
    let fixed = read_social_gan(&half.join("eth/test/biwi_eth.txt"), SOCIAL_GAN_FPS).unwrap();
    let fixed = evaluate_windows("eth", &windows(&fixed), Model::Cv(cv()), 1, |_, _| {}).unwrap();
    let good = run(&half, Model::Cv(cv()));
    assert!(fixed.ade > good.ade + 0.1, "{} vs {}", fixed.ade, good.ade);
    // A forced step: what the data says, or not.
    let path = half.join("eth/test/biwi_eth.txt");
    let (t5, s5) = read_scene_file(&path, Some(5)).unwrap();
    let (t0, s0) = read_scene_file(&path, None).unwrap();
    assert_eq!((s5, s0), (5, 5));
    assert_eq!(t5, t0);
    assert!(read_scene_file(&path, Some(0)).is_err());

    // The command: detected step, and --frame-step.
    let json = |dir: &Path, extra: &[&str]| -> serde_json::Value {
        let mut args = vec![
            "eval-trajectories",
            "--model",
            "cv",
            "--scene",
            "eth",
            "--json",
            "--data",
            dir.to_str().unwrap(),
        ];
        args.extend(extra);
        let o = streetcross(&args);
        assert!(o.status.success(), "{}", text(&o));
        serde_json::from_slice(&o.stdout).unwrap()
    };
    let a = json(&half, &[]);
    let b = json(&double, &[]);
    assert_eq!(a["ade"], b["ade"]);
    assert_eq!(
        (a["frame_step"].as_u64(), b["frame_step"].as_u64()),
        (Some(5), Some(20))
    );
    assert!((a["ade"].as_f64().unwrap() - good.ade).abs() < 1e-12);
    let forced = json(&half, &["--frame-step", "10"]);
    assert!(forced["ade"].as_f64().unwrap() > good.ade + 0.1);
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn most_common_step_of_frame_ids() {
    assert_eq!(most_common_step([0, 10, 20, 30, 1000, 1010]), Some(10));
    assert_eq!(most_common_step([5, 0, 10, 10, 15]), Some(5));
    assert_eq!(
        most_common_step([0, 2, 4, 7, 10]),
        Some(2),
        "tie: the smaller"
    );
    assert_eq!(most_common_step([3, 3]), None);
    assert_eq!(most_common_step([]), None);
}

// --------------------------------------------------------------- TrajNet++

/// A TrajNet++ file: scenes `(id, primary, s, e)` at `fps`, and every
/// `step`-th frame from 0 to `last` a row of pedestrian 1 (x = 0.4 m per
/// step), pedestrian 2 (standing at (5, 5) from frame `step` on) and, at
/// steps 10..=14, pedestrian 3.
fn trajnet_text(step: u64, scenes: &[(u64, u64, u64, u64)], fps: f64, last: u64) -> String {
    let mut text = String::new();
    for &(id, p, s, e) in scenes {
        text.push_str(&format!(
            "{{\"scene\": {{\"id\": {id}, \"p\": {p}, \"s\": {s}, \"e\": {e}, \"fps\": {fps}, \"tag\": [2, []]}}}}\n"
        ));
    }
    for f in (0..=last).step_by(step as usize) {
        let i = f / step;
        text.push_str(&format!(
            "{{\"track\": {{\"f\": {f}, \"p\": 1, \"x\": {}, \"y\": 0.0}}}}\n",
            0.4 * i as f64
        ));
        if i >= 1 {
            text.push_str(&format!(
                "{{\"track\": {{\"f\": {f}, \"p\": 2, \"x\": 5.0, \"y\": 5.0}}}}\n"
            ));
        }
        if (10..=14).contains(&i) {
            text.push_str(&format!(
                "{{\"track\": {{\"f\": {f}, \"p\": 3, \"x\": 1.0, \"y\": {}}}}}\n",
                i as f64
            ));
        }
    }
    text
}

fn trajnet(text: &str, opts: &TrajnetOptions) -> streetcross::Result<datasets::TrajnetData> {
    let (table, scenes) = parse_trajnet(text, "small.ndjson")?;
    trajnet_windows(&table, &scenes, opts)
}

#[test]
fn a_small_trajnet_file_is_windowed_and_scored() {
    // Step 10 (video frame ids), two scenes of 21 frames.
    let text = trajnet_text(10, &[(0, 1, 0, 200), (1, 1, 100, 300)], 2.5, 300);
    let d = trajnet(&text, &TrajnetOptions::default()).unwrap();
    assert_eq!(
        (d.windows.len(), d.fps, d.frame_steps.clone()),
        (2, 2.5, vec![10])
    );
    let w0 = &d.windows[0];
    // The last 20 frames of 0..=200: 10..=200.
    assert!(near(w0.frame_times[0], 10.0 / 25.0, 1e-12));
    assert!(
        w0.frame_times
            .windows(2)
            .all(|t| near(t[1] - t[0], 0.4, 1e-9))
    );
    // Scored: 1 (the primary) and 2 (from frame 10 on, so in all 20).
    // Pedestrian 3 (frames 100..=140) is observed only in scene 1's window
    // (observed frames 110..=180), and never scored.
    let scored = |w: &TrajectoryWindow| -> Vec<u64> {
        w.agents
            .iter()
            .filter(|a| a.scored)
            .map(|a| a.track_id)
            .collect()
    };
    assert_eq!(scored(w0), [1, 2]);
    assert_eq!(w0.agents.len(), 2);
    let w1 = &d.windows[1];
    assert_eq!(scored(w1), [1, 2]);
    assert_eq!(
        w1.agents.iter().map(|a| a.track_id).collect::<Vec<_>>(),
        [1, 2, 3]
    );

    // CV is exact for walkers at constant speed and standing ones.
    let spec = d.spec();
    let cvm = Model::Cv(ConstantVelocity::new(12, d.dt() as f32).unwrap());
    let r = trajectory::evaluate(&spec, &d.windows, cvm, 1, |_, _| {}).unwrap();
    assert_eq!(
        (&r.evaluated, r.evaluated.part(), r.agents),
        (&Evaluated::Trajnet, "all", 4)
    );
    assert!(r.ade < 1e-5 && r.fde < 1e-5, "{r:?}");

    // The same file with frame ids stepping by 1 gives the same result.
    let text1 = trajnet_text(1, &[(0, 1, 0, 20), (1, 1, 10, 30)], 2.5, 30);
    let d1 = trajnet(&text1, &TrajnetOptions::default()).unwrap();
    assert_eq!(d1.frame_steps, [1]);
    let sg = Model::CvGauss(CvGauss::new(ConstantVelocity::new(12, 0.4).unwrap(), 0.1).unwrap());
    let a = trajectory::evaluate(&spec, &d.windows, sg, 1, |_, _| {}).unwrap();
    let b = trajectory::evaluate(&d1.spec(), &d1.windows, sg, 1, |_, _| {}).unwrap();
    assert_eq!(a, b);
    for (x, y) in d.windows.iter().zip(&d1.windows) {
        assert_eq!((&x.observed, &x.agents), (&y.observed, &y.agents));
        assert_eq!(x.frame_times, y.frame_times);
    }

    // t_obs / t_pred: 9 + 12 = 21 frames still fit; 10 + 12 do not.
    let o = TrajnetOptions {
        t_obs: 9,
        ..TrajnetOptions::default()
    };
    let d9 = trajnet(&text, &o).unwrap();
    assert_eq!(d9.windows[0].frame_times.len(), 21);
    assert_eq!(d9.windows[0].t_obs, 9);
    let o = TrajnetOptions {
        t_obs: 10,
        ..TrajnetOptions::default()
    };
    let e = trajnet(&text, &o).unwrap_err().to_string();
    assert!(
        e.contains("scene 0 has 21 frames") && e.contains("fewer than the 22"),
        "{e}"
    );
    // A given frame step overrides the scenes'.
    let o = TrajnetOptions {
        frame_step: Some(20),
        t_obs: 4,
        t_pred: 6,
    };
    let d20 = trajnet(&text, &o).unwrap();
    assert!(
        d20.windows[0]
            .frame_times
            .windows(2)
            .all(|t| near(t[1] - t[0], 0.4, 1e-9))
    );
    assert_eq!(d20.frame_steps, [20]);
}

#[test]
fn trajnet_problems_are_clear_errors() {
    let opts = TrajnetOptions::default();
    let err = |text: &str| trajnet(text, &opts).unwrap_err().to_string();
    let good = trajnet_text(1, &[(0, 1, 0, 20)], 2.5, 30);

    // Parse errors name the line.
    let e = err(&format!(
        "{good}{{\"track\": {{\"f\": 3, \"p\": 1, \"x\": 1}}}}\n"
    ));
    assert!(
        e.contains("small.ndjson line") && e.contains("has no \"y\""),
        "{e}"
    );
    let e = err(&format!("{good}not json\n"));
    assert!(e.contains("not valid JSON"), "{e}");
    let e = err("{\"scene\": {\"id\": 0, \"p\": 1, \"s\": 0, \"e\": 20, \"fps\": -1}}\n");
    assert!(
        e.contains("line 1") && e.contains("fps must be a number > 0"),
        "{e}"
    );
    let e = err("{\"scene\": {\"id\": 0, \"p\": 1, \"s\": 9, \"e\": 3}}\n");
    assert!(e.contains("starts after it ends"), "{e}");
    // Scene problems name the scene.
    let e = err(&trajnet_text(1, &[(4, 1, 0, 10)], 2.5, 30));
    assert!(e.contains("scene 4 has 11 frames"), "{e}");
    let e = err(&trajnet_text(1, &[(5, 3, 0, 20)], 2.5, 30));
    assert!(
        e.contains("scene 5: primary pedestrian 3 has no row"),
        "{e}"
    );
    let e = err(&trajnet_text(10, &[(6, 1, 0, 205)], 2.5, 300));
    assert!(e.contains("not a whole number of steps of 10"), "{e}");
    let two_rates = trajnet_text(1, &[(0, 1, 0, 20)], 2.5, 30)
        + "{\"scene\": {\"id\": 7, \"p\": 1, \"s\": 5, \"e\": 25, \"fps\": 5}}\n";
    let e = err(&two_rates);
    assert!(
        e.contains("different frame rates") && e.contains("scene 7"),
        "{e}"
    );
    let e = err("{\"track\": {\"f\": 0, \"p\": 1, \"x\": 0, \"y\": 0}}\n");
    assert!(e.contains("no scene lines"), "{e}");
    let e = err(
        "{\"scene\": {\"id\": 8, \"p\": 1, \"s\": 0, \"e\": 20}}\n{\"track\": {\"f\": 0, \"p\": 1, \"x\": 0, \"y\": 0}}\n",
    );
    assert!(e.contains("scene 8: fewer than two frames"), "{e}");
    // Many bad scenes: every one listed, up to 20, then a count.
    let many: Vec<(u64, u64, u64, u64)> = (0..25).map(|i| (i, 1, 0, 5)).collect();
    let e = trajnet(&trajnet_text(1, &many, 2.5, 30), &opts).unwrap_err();
    assert_eq!(e.problems().len(), 21);
    assert!(e.problems()[20].contains("5 more"), "{e}");
    // Bad options.
    let o = TrajnetOptions { t_pred: 0, ..opts };
    assert!(trajnet(&good, &o).is_err());
    let o = TrajnetOptions {
        frame_step: Some(0),
        ..opts
    };
    assert!(trajnet(&good, &o).is_err());
    // A missing file names it.
    let e = read_trajnet_windows(Path::new("/no/such/file.ndjson"), &opts)
        .unwrap_err()
        .to_string();
    assert!(e.contains("/no/such/file.ndjson"), "{e}");
}

#[test]
fn trajnet_on_lcas_matches_the_lcas_protocol() {
    let Some(dir) = shared(LCAS_FILE) else { return };
    let path = dir.join(LCAS_FILE);
    let d = read_trajnet_windows(&path, &TrajnetOptions::default()).unwrap();
    assert_eq!(
        (d.windows.len(), d.fps, d.frame_steps.clone()),
        (889, 2.5, vec![1])
    );
    let (table, scenes) = streetcross::io::tracks::read_trajnet(&path).unwrap();
    let test = lcas_windows(&table, &scenes, Split::Test).unwrap();
    assert_eq!(test.len(), 126);
    let mut same = Vec::new();
    for w in &test {
        let id = w.key.trim_start_matches("lcas scene ");
        let t = d
            .windows
            .iter()
            .find(|x| x.key == format!("trajnetpp scene {id}"))
            .unwrap();
        assert_eq!(
            (&t.frame_times, &t.observed, &t.agents),
            (&w.frame_times, &w.observed, &w.agents),
            "{}",
            w.key
        );
        same.push(t.clone());
    }
    let p = Dataset::Lcas.protocol();
    let m = Model::CvS(CvS::new(
        ConstantVelocity::new(p.t_pred, p.dt as f32).unwrap(),
    ));
    let a = evaluate_dataset_windows(Dataset::Lcas, Split::Test, &test, m, 1, |_, _| {}).unwrap();
    let b = trajectory::evaluate(&d.spec(), &same, m, 1, |_, _| {}).unwrap();
    assert_eq!(
        (a.ade, a.fde, a.prob, a.agents),
        (b.ade, b.fde, b.prob, b.agents)
    );
}

#[test]
fn cli_trajnet_json_fits_and_errors() {
    let dir = temp_dir("trajnet_cli");
    let file = dir.join("small.ndjson");
    std::fs::write(
        &file,
        trajnet_text(10, &[(0, 1, 0, 200), (1, 1, 100, 300)], 2.5, 300),
    )
    .unwrap();
    let f = file.to_str().unwrap();
    let run = |extra: &[&str]| {
        let mut args = vec!["eval-trajectories", "--dataset", "trajnetpp", "--data", f];
        args.extend(extra);
        streetcross(&args)
    };
    let o = run(&["--model", "cv", "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        (v["dataset"].as_str(), v["split"].as_str()),
        (Some("trajnetpp"), Some("all"))
    );
    assert_eq!(
        (v["windows"].as_u64(), v["agents"].as_u64()),
        (Some(2), Some(4))
    );
    assert_eq!(v["fps"], 2.5);
    assert_eq!(v["frame_steps"], serde_json::json!([10]));
    assert_eq!(
        (v["t_obs"].as_u64(), v["t_pred"].as_u64()),
        (Some(8), Some(12))
    );
    assert!(v["nll"].is_null() && v["min_ade_20"].is_null(), "{v}");

    // cv-gauss needs its a: given, or fitted on the file with the flag.
    let o = run(&["--model", "cv-gauss"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("--cv-sigma-a") && text(&o).contains("--fit-on-eval"));
    let o = run(&["--model", "cv-gauss", "--cv-sigma-a", "0.1", "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["nll"].as_f64().is_some_and(f64::is_finite), "{v}");
    assert!((v["cv_sigma_a"].as_f64().unwrap() - 0.1).abs() < 1e-7);
    assert!(v["fit_source"].is_null());
    // Fitted on the file itself: CV is exact here but for rounding, so a is ~0.
    let o = run(&["--model", "cv-gauss", "--fit-on-eval", "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["cv_sigma_a"].as_f64().is_some_and(|a| a < 1e-4), "{v}");
    assert!(
        v["fit_source"]
            .as_str()
            .unwrap()
            .contains("small.ndjson itself"),
        "{v}"
    );
    // cv-k without a training split: k = 1, said on stderr.
    let o = run(&["--model", "cv-k"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("k = 1"));
    let o = run(&["--model", "cv-k", "--fit-on-eval", "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    // Every k is exact here but for rounding: any k of 1..=7.
    assert!(
        v["cv_k"].as_u64().is_some_and(|k| (1..=7).contains(&k)),
        "{v}"
    );
    assert!(v["fit_source"].as_str().unwrap().contains("small.ndjson"));
    // cv-s and an IA-TCNN model of the wrong shape.
    let o = run(&["--model", "cv-s"]);
    assert!(o.status.success(), "{}", text(&o));
    let o = run(&[
        "--weights",
        "weights/example/ia_tcnn_xy_eth.safetensors",
        "--t-obs",
        "9",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("t_obs 9"), "{}", text(&o));
    let o = run(&[
        "--weights",
        "weights/example/ia_tcnn_xy_eth.safetensors",
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));

    // Usage errors exit 2, data errors 1.
    let o = streetcross(&[
        "eval-trajectories",
        "--dataset",
        "trajnetpp",
        "--model",
        "cv",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("--data FILE.ndjson"));
    for bad in [
        vec!["--model", "cv", "--split", "test"],
        vec!["--model", "cv", "--cv-k", "3"],
        vec!["--model", "cv-k", "--cv-k", "9"],
        vec!["--model", "cv-k", "--cv-k", "2", "--fit-on-eval"],
        vec!["--model", "cv", "--t-obs", "0"],
        vec!["--model", "cv", "--frame-step", "0"],
        vec!["--model", "lstm"],
    ] {
        let o = run(&bad);
        assert_eq!(o.status.code(), Some(2), "{bad:?}: {}", text(&o));
    }
    std::fs::write(
        &file,
        "{\"scene\": {\"id\": 0, \"p\": 1, \"s\": 0, \"e\": 20, \"fps\": \"x\"}}\n",
    )
    .unwrap();
    let o = run(&["--model", "cv"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o).contains("small.ndjson line 1"), "{}", text(&o));
    let _ = std::fs::remove_dir_all(&dir);
}

// ------------------------------------------------------------- the command

#[test]
fn cli_baselines_on_eth_ucy() {
    // cv-k with a given k needs no training split.
    let o = streetcross(&[
        "eval-trajectories",
        "--model",
        "cv-k",
        "--cv-k",
        "1",
        "--scene",
        "eth",
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let r = eth_ucy::evaluate("eth", &data_dir(), Model::Cv(cv()), 1, |_, _| {}).unwrap();
    assert_eq!(v["ade"].as_f64(), Some(r.ade));
    assert_eq!(
        (v["model"].as_str(), v["cv_k"].as_u64()),
        (Some("cv-k"), Some(1))
    );

    // Missing training data: a clear error.
    let o = streetcross(&[
        "eval-trajectories",
        "--model",
        "cv-gauss",
        "--scene",
        "eth",
        "--train-data",
        "/no/such/folder",
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        text(&o).contains("/no/such/folder/eth/train") && text(&o).contains("--train-data"),
        "{}",
        text(&o)
    );
    // Options of other data sets, and wrong parameters, are usage errors.
    for bad in [
        vec!["--model", "cv", "--cv-sigma-a", "0.1"],
        vec!["--model", "cv-gauss", "--cv-sigma-a", "-1"],
        vec!["--model", "cv-k", "--fit-on-eval"],
        vec!["--model", "cv", "--t-obs", "9"],
        vec![
            "--model",
            "cv-s",
            "--weights",
            "weights/example/ia_tcnn_xy_eth.safetensors",
        ],
    ] {
        let mut args = vec!["eval-trajectories", "--scene", "eth"];
        args.extend(&bad);
        let o = streetcross(&args);
        assert_eq!(o.status.code(), Some(2), "{bad:?}: {}", text(&o));
    }

    // Fitted on the training split when the project's data is there.
    if shared("eth_ucy/hotel/train").is_none() {
        return;
    }
    let o = streetcross(&["eval-trajectories", "--model", "cv-gauss", "--scene", "all"]);
    assert!(o.status.success(), "{}", text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 7, "{stdout}");
    for line in &lines[1..] {
        let cells: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(cells.len(), 13, "{line}");
        for c in &cells[7..12] {
            assert!(c.parse::<f64>().is_ok_and(f64::is_finite), "{line}");
        }
    }
    assert!(
        lines[1]
            .split_whitespace()
            .last()
            .unwrap()
            .starts_with("a="),
        "{stdout}"
    );
    assert!(
        lines[6].starts_with("average") && lines[6].ends_with(" -"),
        "{stdout}"
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("eth: cv-gauss fitted on") && stderr.contains("eth/train"));
    let o = streetcross(&[
        "eval-trajectories",
        "--model",
        "cv-k",
        "--scene",
        "hotel",
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(
        v["cv_k"].as_u64().is_some_and(|k| (1..=7).contains(&k)),
        "{v}"
    );
    assert!(
        v["fit_source"].as_str().unwrap().contains("hotel/train"),
        "{v}"
    );
}

#[test]
fn cli_baselines_on_lcas_and_dut() {
    for dataset in Dataset::ALL {
        let file = match dataset {
            Dataset::Lcas => LCAS_FILE,
            Dataset::Dut => datasets::DUT_DIR,
        };
        if shared(file).is_none() {
            continue;
        }
        for model in ["cv-k", "cv-gauss", "cv-s"] {
            let o = streetcross(&[
                "eval-trajectories",
                "--dataset",
                dataset.name(),
                "--model",
                model,
                "--json",
                "--threads",
                "1",
            ]);
            assert!(o.status.success(), "{}", text(&o));
            let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
            assert_eq!(v["model"], model);
            let sampled = v["min_ade_20"].as_f64();
            assert_eq!(sampled.is_some(), model != "cv-k", "{v}");
            assert_eq!(v["nll"].as_f64().is_some(), model == "cv-gauss", "{v}");
            if let Some(m) = sampled {
                assert!(m < v["ade"].as_f64().unwrap(), "{v}");
            }
            if model != "cv-s" {
                let train = format!("{dataset} train");
                assert_eq!(v["fit_source"].as_str(), Some(train.as_str()), "{v}");
            }
        }
        let o = streetcross(&[
            "eval-trajectories",
            "--dataset",
            dataset.name(),
            "--model",
            "cv-k",
            "--fit-on-eval",
        ]);
        assert_eq!(o.status.code(), Some(2));
    }
}
