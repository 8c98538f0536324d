pub mod atomic;
pub mod cloud;
pub mod pcd;
pub mod ply;

pub use cloud::{read_cloud, PointCloud};
