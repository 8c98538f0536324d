pub mod mesh_file;
pub mod obj;
pub mod off;
pub mod ply;
pub mod ply_mesh;
pub mod stl;
