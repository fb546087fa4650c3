//! Weight files with their config. The first byte picks the mode: any bytes
//! as a weight file, or the rest as the config JSON of a small shipped
//! test model of each kind (IA-TCNN, AtteNet, ARCP) whose tensors are kept
//! (NCP and forest files come in through the first mode).
//! A network that loads runs one forward pass on zeros: a config the
//! loader accepts must give a network that runs.
#![no_main]

use std::collections::{BTreeMap, HashMap};
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use streetcross::Isa;
use streetcross::io::tensor::Tensor;
use streetcross::io::tensor_file::{read_tensors_from_bytes, tensors_to_bytes};
use streetcross::io::weights::WeightFile;
use streetcross::kernels::ThreadPool;
use streetcross::nets::Network;
use streetcross::nets::arcp::ArcpInputs;

static MODELS: [&[u8]; 3] = [
    include_bytes!("../../tests/golden/ia_tcnn_xy.safetensors"),
    include_bytes!("../../tests/golden/attenet_small.safetensors"),
    include_bytes!("../../tests/golden/arcp_motion_only.safetensors"),
];

fn tensors(k: usize) -> &'static BTreeMap<String, Tensor> {
    static ALL: OnceLock<Vec<BTreeMap<String, Tensor>>> = OnceLock::new();
    &ALL.get_or_init(|| {
        MODELS
            .iter()
            .map(|b| read_tensors_from_bytes(b, "model").expect("a shipped test model"))
            .collect()
    })[k]
}

fn pool() -> &'static ThreadPool {
    static POOL: OnceLock<ThreadPool> = OnceLock::new();
    POOL.get_or_init(|| ThreadPool::new(2).expect("a pool"))
}

/// Inputs larger than this are not run: a config may ask for any size,
/// and the loader's own limits are what is under test, not the machine's
/// memory.
const MAX_INPUT: usize = 1 << 22;

fn run(net: &Network) {
    let pool = pool();
    match net {
        Network::IaTcnn(n) => {
            let c = n.config();
            let len = c.n_max * c.t_obs;
            if len * c.profile.features() > MAX_INPUT {
                return;
            }
            let mut ws = n.workspace(1);
            let window = vec![0.0; len * c.profile.features()];
            let _ = n.forward(pool, &window, &vec![1.0; len], &mut ws);
        }
        Network::Attenet(n) => {
            let size = n.config().preprocess().size;
            if size * size * 3 > MAX_INPUT {
                return;
            }
            let mut ws = n.workspace(1);
            let _ = n.forward(pool, &vec![0.0; size * size * 3], &mut ws);
        }
        Network::Arcp(n) => {
            let window_len = n.tcnn().map_or(0, |t| {
                let c = t.config();
                c.n_max * c.t_obs * c.profile.features()
            });
            let mask_len = n.tcnn().map_or(0, |t| t.config().n_max * t.config().t_obs);
            let image_len = n.attenet().map_or(0, |a| {
                let s = a.config().preprocess().size;
                s * s * 3
            });
            if window_len + image_len > MAX_INPUT {
                return;
            }
            let mut ws = n.workspace(1);
            let (window, mask, image) = (
                vec![0.0; window_len],
                vec![1.0; mask_len],
                vec![0.0; image_len],
            );
            let inputs = ArcpInputs {
                window: n.tcnn().map(|_| window.as_slice()),
                mask: n.tcnn().map(|_| mask.as_slice()),
                image: n.attenet().map(|_| image.as_slice()),
            };
            let _ = n.forward(pool, inputs, &mut ws);
        }
        Network::Ncp(n) => {
            let c = n.tcnn().config();
            let len = c.n_max * c.t_obs;
            let s = n.attenet().config().preprocess().size;
            if len * c.profile.features() + s * s * 3 > MAX_INPUT {
                return;
            }
            let mut ws = n.workspace(1);
            let window = vec![0.0; len * c.profile.features()];
            let image = vec![0.0; s * s * 3];
            let _ = n.forward(pool, &window, &vec![1.0; len], Some(&image), &mut ws);
        }
        Network::Forest(f) => {
            if f.feature_count() > MAX_INPUT {
                return;
            }
            let _ = f.predict(&vec![0.0; f.feature_count()]);
        }
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    let bytes = if mode < 128 {
        rest.to_vec()
    } else {
        let tensors = tensors(mode as usize % MODELS.len());
        let list: Vec<(&str, &[usize], &[f32])> = tensors
            .iter()
            .map(|(n, t)| (n.as_str(), t.shape.as_slice(), t.data.as_slice()))
            .collect();
        let config = String::from_utf8_lossy(rest).into_owned();
        let meta = HashMap::from([("config".to_string(), config)]);
        tensors_to_bytes(&list, Some(&meta)).expect("valid tensors")
    };
    let Ok(file) = WeightFile::from_bytes(&bytes, "<fuzz>") else {
        return;
    };
    if let Ok(net) = Network::from_weights(&file, Isa::detect()) {
        run(&net);
    }
});
