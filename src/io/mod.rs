pub mod atomic;
pub mod ply;
