//! The tensor types every reader and writer of `io` shares: dense f32 and
//! i32 tensors and a header's listing of one tensor. A module of their own
//! so that the parser ([`super::tensor_file`]) and the weight store
//! ([`super::weights`]) both use them without using each other's.

/// A dense row-major f32 tensor.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    /// Size of every axis, outermost first.
    pub shape: Vec<usize>,
    /// The elements, row-major; `data.len()` is the product of `shape`.
    pub data: Vec<f32>,
}

/// A dense row-major i32 tensor (index arrays such as a forest's nodes).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct IntTensor {
    /// Size of every axis, outermost first.
    pub shape: Vec<usize>,
    /// The elements, row-major; `data.len()` is the product of `shape`.
    pub data: Vec<i32>,
}

/// One tensor as the file's header lists it (for `streetcross inspect`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TensorInfo {
    /// The tensor's name.
    pub name: String,
    /// The dtype as stored: `"F32"`, `"F16"`, `"BF16"`, `"I64"`, ...
    pub dtype: String,
    /// The shape as stored.
    pub shape: Vec<usize>,
}
