//! Renderers: the `Renderer` trait and its backends. The stages do not know
//! which backend runs.

pub mod proxy;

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
    /// 1 / camera-frame depth per pixel (0 = nothing): see [`Frame::depth_at`].
    pub inv_depth: Vec<f32>,
    /// Shaded RGB preview (row-major, 3 bytes a pixel), when asked for.
    pub rgb: Option<Vec<u8>>,
}

impl Frame {
    /// An empty frame (nothing drawn), with or without the RGB preview.
    pub fn empty(rgb: bool) -> Frame {
        Frame {
            instance: vec![0; SIZE * SIZE],
            inv_depth: vec![0.0; SIZE * SIZE],
            rgb: rgb.then(|| vec![0; SIZE * SIZE * 3]),
        }
    }

    /// Clears the frame for reuse (no reallocation).
    pub fn clear(&mut self, rgb: bool) {
        self.instance.fill(0);
        self.inv_depth.fill(0.0);
        match (&mut self.rgb, rgb) {
            (Some(buf), true) => buf.fill(0),
            (slot, true) => *slot = Some(vec![0; SIZE * SIZE * 3]),
            (slot, false) => *slot = None,
        }
    }

    /// Depth in metres at pixel `i` (`f32::INFINITY` where nothing was drawn).
    pub fn depth_at(&self, i: usize) -> f32 {
        let v = self.inv_depth[i];
        if v > 0.0 {
            1.0 / v
        } else {
            f32::INFINITY
        }
    }
}

/// The renderer backends a stage config can name (plain data: the live
/// renderer is built by [`RendererKind::build`] inside the stage's run).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RendererKind {
    /// The embedded proxy rasteriser ([`proxy::ProxyRenderer`]).
    Proxy,
}

impl RendererKind {
    /// The renderer.
    pub fn build(self) -> Box<dyn Renderer> {
        match self {
            RendererKind::Proxy => Box::new(proxy::ProxyRenderer),
        }
    }
}

/// Something that turns a scene and a camera into a frame.
pub trait Renderer: Sync {
    /// The backend's name (recorded in the manifest).
    fn name(&self) -> &'static str;
    /// Renders one view into `frame` (cleared first), reusing its buffers.
    fn render_into(&self, scene: &Scene, camera: &Camera, rgb: bool, frame: &mut Frame);

    /// Renders one view into a new frame.
    fn render(&self, scene: &Scene, camera: &Camera, rgb: bool) -> Frame {
        let mut frame = Frame::empty(rgb);
        self.render_into(scene, camera, rgb, &mut frame);
        frame
    }
}
