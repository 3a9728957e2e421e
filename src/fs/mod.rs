//! File-system helpers shared by the model loader and the output writers, so that neither
//! layer depends on the other: atomic writes ([`atomic`]) and float32 `.npy` files (`npy`).

pub mod atomic;
pub(crate) mod npy;
