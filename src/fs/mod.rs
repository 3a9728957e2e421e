//! File-system helpers shared by the model loader, the sources and the output writers, so that
//! no layer depends on another: atomic writes ([`atomic`]), float32 `.npy` files (`npy`) and
//! resolving paths ([`resolve`]).

pub mod atomic;
pub(crate) mod npy;
pub mod resolve;
