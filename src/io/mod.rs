pub mod atomic;
pub mod cloud;
pub mod crop;
pub mod mesh_file;
pub mod obj;
pub mod off;
pub mod pcd;
pub mod ply;
pub mod ply_mesh;
pub mod stl;

pub use cloud::{read_cloud, PointCloud};
