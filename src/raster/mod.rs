//! Rasterization for partial views: the GPU z-buffer of a mesh seen by
//! cameras and the visibility of its surface points, with a CPU twin. It is
//! not a network operator, so it sits beside `nn` on the kernels' runtime
//! (`gpu`), below the data generation that renders views with it.

pub mod zbuffer;
