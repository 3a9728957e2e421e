//! File-system helpers shared by the model loader (`npy`) and the output writers, so that
//! neither layer depends on the other.

pub mod atomic;
pub mod resolve;
