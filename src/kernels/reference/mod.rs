//! Naive scalar reference kernels: the truth the fast kernels are tested
//! against. Plain loops in the most obvious order, no `unsafe`, no tricks.

pub mod activation;
pub mod conv1d;
pub mod conv2d;
