//! Renderers: the `Renderer` trait and its backends. The stages do not know
//! which backend runs.

pub mod calibrate;
pub mod draw;
pub mod proxy;
pub mod sizes;

use crate::geometry::Camera;
use crate::scene::Scene;

/// Image width and height in pixels.
pub const SIZE: usize = 300;

/// One rendered view.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Instance id per pixel, row-major from the top-left; 0 = nothing,
    /// otherwise index + 1 into `Scene::objects`.
    pub instance: Vec<u32>,
    /// Camera-frame depth per pixel in metres (`f32::INFINITY` = nothing).
    pub depth: Vec<f32>,
    /// Shaded RGB preview (row-major, 3 bytes a pixel), when asked for.
    pub rgb: Option<Vec<u8>>,
}

/// Something that turns a scene and a camera into a frame.
pub trait Renderer: Sync {
    /// The backend's name (recorded in the manifest).
    fn name(&self) -> &'static str;
    /// Renders one view.
    fn render(&self, scene: &Scene, camera: &Camera, rgb: bool) -> Frame;
}
