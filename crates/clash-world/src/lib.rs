//! The built-in world of clash: seeded procedural houses that an agent navigates and sees.
//!
//! - [`house`] generates scenes, [`scene`] is their JSON file format;
//! - [`nav`] is the free space, motion with sliding and the free-space grid;
//! - [`geodesic`] computes geodesic distance fields and paths;
//! - [`render`] ray-casts RGB-D views, panoramas, LiDAR scans; [`image_io`] writes PNGs;
//! - [`pointgoal`] draws point-goal episodes for the point-goal controllers;
//! - [`env`] is the [`clash_core::Environment`] implementation;
//! - [`episodes`] samples R2R-style paths and [`speaker`] writes their instructions.

pub mod env;
pub mod episodes;
pub mod error;
pub mod geodesic;
pub mod house;
pub mod image_io;
pub mod nav;
pub mod pointgoal;
pub mod render;
pub mod reverie;
pub mod scene;
pub mod speaker;
pub mod world;

pub use env::WorldEnv;
pub use error::WorldError;
pub use world::{load_scene, save_scene, scene_id, scene_name, SceneLibrary, World};
