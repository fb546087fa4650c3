//! Files in and out: safetensors weights with their config, named tensors.
#![forbid(unsafe_code)]

pub mod dtype;
pub mod image;
pub mod tensor;
pub mod tensor_file;
pub mod tracks;
pub mod weights;
