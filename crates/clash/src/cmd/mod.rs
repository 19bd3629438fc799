pub mod bench;
pub mod data;
pub mod eval;
pub mod gen;
pub mod render;
pub mod train;
