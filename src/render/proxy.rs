//! The proxy renderer: rasterises the scene's boxes with a z-buffer into
//! an instance buffer, a depth buffer and a shaded RGB preview. No
//! simulator: a stand-in for THOR's frames built from what ALFRED records.

use super::{Frame, Renderer, SIZE};
use crate::geometry::Camera;
use crate::scene::{box_corners, Kind, Scene};

/// Near clipping distance in metres.
const NEAR: f64 = 0.05;

/// The proxy backend.
#[derive(Debug, Clone, Copy, Default)]
pub struct ProxyRenderer;

/// The 12 triangles of a box, as corner indices (corner bit 0 = +x, 1 = +y, 2 = +z),
/// with the outward normal axis of their face.
const FACES: [([usize; 4], usize, f64); 6] = [
    ([0, 2, 6, 4], 0, -1.0),
    ([1, 3, 7, 5], 0, 1.0),
    ([0, 1, 5, 4], 1, -1.0),
    ([2, 3, 7, 6], 1, 1.0),
    ([0, 1, 3, 2], 2, -1.0),
    ([4, 5, 7, 6], 2, 1.0),
];

/// A colour per class (stable across runs: FNV-1a of the name).
pub fn class_color(class: &str) -> [u8; 3] {
    let mut h: u32 = 0x811c_9dc5;
    for b in class.bytes() {
        h ^= b as u32;
        h = h.wrapping_mul(0x0100_0193);
    }
    [
        64 + (h & 0x7f) as u8 + 32,
        64 + ((h >> 8) & 0x7f) as u8 + 32,
        64 + ((h >> 16) & 0x7f) as u8 + 32,
    ]
}

struct Target<'a> {
    instance: &'a mut [u32],
    /// 1 / depth (0 = nothing): nearer is larger, and no division per pixel.
    inv_depth: &'a mut [f32],
    rgb: Option<&'a mut [u8]>,
    /// Per instance id: whether what lies in a container is drawn over it
    /// too (an openable receptacle: its fitted box is the open door or
    /// drawer, which overlaps its neighbours' insides).
    through: &'a [bool],
    /// Four rows of 1/z values being drawn (never cleared: each row is
    /// written before it is read).
    z: &'a mut [[f32; SIZE]; 4],
}

/// Rasterises one triangle given in camera coordinates (all depths >= NEAR);
/// pixels of `over` (the object's container, an instance id), and for an
/// object with a container those of openable receptacles, are overwritten
/// whatever their depth. Each row visits only the pixel
/// centres inside the triangle (the span where all three edge functions
/// are non-negative), so cost follows covered pixels, not the bounding box.
fn raster(cam: &Camera, tri: [[f64; 3]; 3], id: u32, over: u32, color: [u8; 3], t: &mut Target) {
    let mut p = [(0.0, 0.0, 0.0); 3];
    for (q, c) in p.iter_mut().zip(&tri) {
        let (u, v) = cam.project_camera(*c);
        *q = (u, v, 1.0 / c[2]);
    }
    let area = (p[1].0 - p[0].0) * (p[2].1 - p[0].1) - (p[1].1 - p[0].1) * (p[2].0 - p[0].0);
    if area.abs() < 1e-12 {
        return;
    }
    let n = SIZE as f64;
    let miny = p
        .iter()
        .map(|q| q.1)
        .fold(f64::INFINITY, f64::min)
        .floor()
        .max(0.0);
    let maxy = p
        .iter()
        .map(|q| q.1)
        .fold(f64::NEG_INFINITY, f64::max)
        .ceil()
        .min(n);
    if miny >= maxy {
        return;
    }
    let inv = 1.0 / area;
    // Normalised edge functions w_k(x, y) = a_k x + b_k y + c_k (w0 + w1 + w2 = 1).
    let edge = |a: (f64, f64, f64), b: (f64, f64, f64)| {
        let ea = -(b.1 - a.1) * inv;
        let eb = (b.0 - a.0) * inv;
        let ec = ((b.1 - a.1) * a.0 - (b.0 - a.0) * a.1) * inv;
        (ea, eb, ec)
    };
    let e = [edge(p[1], p[2]), edge(p[2], p[0]), edge(p[0], p[1])];
    let mut spans: Spans = Spans::new();
    for py in miny as usize..maxy as usize {
        let y = py as f64 + 0.5;
        // The x-interval of pixel centres where every w_k >= 0.
        let (mut lo, mut hi) = (0.5f64, n - 0.5);
        for &(a, b, c) in &e {
            let r = b * y + c;
            if a > 0.0 {
                lo = lo.max(-r / a);
            } else if a < 0.0 {
                hi = hi.min(-r / a);
            } else if r < 0.0 {
                lo = f64::INFINITY;
            }
        }
        if lo > hi {
            continue;
        }
        let x0 = (lo - 0.5).ceil().max(0.0) as usize;
        let x1 = ((hi - 0.5).floor() as i64).min(SIZE as i64 - 1);
        if x1 < x0 as i64 {
            continue;
        }
        // 1/z is linear in screen space: evaluate it at x0 and step along the row.
        let iz_at = |x: f64| {
            let w0 = e[0].0 * x + e[0].1 * y + e[0].2;
            let w1 = e[1].0 * x + e[1].1 * y + e[1].2;
            w0 * p[0].2 + w1 * p[1].2 + (1.0 - w0 - w1) * p[2].2
        };
        let start = iz_at(x0 as f64 + 0.5);
        let step = iz_at(x0 as f64 + 1.5) - start;
        let row = py * SIZE;
        let mut iz = start;
        if over == 0 && t.rgb.is_none() {
            // The common case (no preview, no container): rows are
            // gathered and drawn four at a time.
            spans.push(Span {
                at: row + x0,
                len: x1 as usize + 1 - x0,
                start,
                step,
            });
            if spans.len() == 4 {
                fill4(&spans, id, t);
                spans.clear();
            }
            continue;
        }
        for i in row + x0..=row + x1 as usize {
            let z = iz as f32;
            iz += step;
            let n = t.instance[i];
            let through = || t.through.get(n as usize).copied().unwrap_or(false);
            if z > t.inv_depth[i] || (over != 0 && (n == over || through())) {
                t.inv_depth[i] = z;
                t.instance[i] = id;
                if let Some(rgb) = t.rgb.as_deref_mut() {
                    rgb[3 * i..3 * i + 3].copy_from_slice(&color);
                }
            }
        }
    }
    for sp in &spans {
        fill_row(sp, sp.len, sp.start, id, t);
    }
}

/// One row's run of covered pixel centres: from buffer index `at`, `len`
/// pixels, 1/z `start` at the first and `step` more at each next one.
#[derive(Clone, Copy)]
struct Span {
    at: usize,
    len: usize,
    start: f64,
    step: f64,
}

/// Up to four rows waiting to be drawn.
struct Spans {
    rows: [Span; 4],
    n: usize,
}

impl Spans {
    fn new() -> Self {
        let none = Span {
            at: 0,
            len: 0,
            start: 0.0,
            step: 0.0,
        };
        Spans {
            rows: [none; 4],
            n: 0,
        }
    }
    fn push(&mut self, s: Span) {
        self.rows[self.n] = s;
        self.n += 1;
    }
    fn len(&self) -> usize {
        self.n
    }
    fn clear(&mut self) {
        self.n = 0;
    }
}

impl<'a> IntoIterator for &'a Spans {
    type Item = &'a Span;
    type IntoIter = std::slice::Iter<'a, Span>;
    fn into_iter(self) -> Self::IntoIter {
        self.rows[..self.n].iter()
    }
}

/// Depth-tests a run of pixels against their 1/z values `z`: a branch-free
/// loop the compiler turns into vector compares and blends.
#[inline]
fn blend(z: &[f32], depth: &mut [f32], inst: &mut [u32], id: u32) {
    for ((z, d), n) in z.iter().zip(depth.iter_mut()).zip(inst.iter_mut()) {
        // All ones where nearer: selects by masks, not branches.
        let m = u32::from(*z > *d).wrapping_neg();
        *n = (id & m) | (*n & !m);
        *d = f32::from_bits((z.to_bits() & m) | (d.to_bits() & !m));
    }
}

/// Depth-tests and writes pixels `from..sp.len` of a row, 1/z being `iz`
/// at pixel `from` (the same sums, in the same order, as a row drawn on
/// its own).
fn fill_row(sp: &Span, len: usize, iz: f64, id: u32, t: &mut Target) {
    let from = sp.len - len;
    let mut iz = iz;
    let z = &mut t.z[0];
    for v in &mut z[..len] {
        *v = iz as f32;
        iz += sp.step;
    }
    let range = sp.at + from..sp.at + sp.len;
    blend(
        &t.z[0][..len],
        &mut t.inv_depth[range.clone()],
        &mut t.instance[range],
        id,
    );
}

/// Four rows of one triangle at once: each row's 1/z is a running sum
/// (`iz += step`, one add after another, exactly as a row drawn on its
/// own), so a row alone waits on every add; four independent sums keep
/// the core busy, and the depth test then runs on whole rows. Rows of one
/// triangle never share a pixel, so the order they are drawn in changes
/// nothing.
fn fill4(spans: &Spans, id: u32, t: &mut Target) {
    let r = &spans.rows;
    let common = r.iter().map(|s| s.len).min().unwrap_or(0);
    let step = [r[0].step, r[1].step, r[2].step, r[3].step];
    let mut iz = [r[0].start, r[1].start, r[2].start, r[3].start];
    let z = &mut *t.z;
    // Pixel k of the four rows in turn: the index is the interleaving.
    #[allow(clippy::needless_range_loop)]
    for k in 0..common {
        for j in 0..4 {
            z[j][k] = iz[j] as f32;
            iz[j] += step[j];
        }
    }
    for ((zj, sp), (izj, stepj)) in z.iter_mut().zip(r).zip(iz.iter_mut().zip(step)) {
        for v in &mut zj[common..sp.len] {
            *v = *izj as f32;
            *izj += stepj;
        }
    }
    for (zj, sp) in t.z.iter().zip(r) {
        let range = sp.at..sp.at + sp.len;
        blend(
            &zj[..sp.len],
            &mut t.inv_depth[range.clone()],
            &mut t.instance[range],
            id,
        );
    }
}

/// Clips a quad (camera coordinates) to depth >= NEAR: at most five
/// corners, in a fixed array (no allocation per face).
fn clip_near(poly: &[[f64; 3]; 4]) -> ([[f64; 3]; 6], usize) {
    let mut out = [[0.0; 3]; 6];
    let mut n = 0;
    for i in 0..4 {
        let a = poly[i];
        let b = poly[(i + 1) % 4];
        let (ina, inb) = (a[2] >= NEAR, b[2] >= NEAR);
        if ina {
            out[n] = a;
            n += 1;
        }
        if ina != inb {
            let s = (NEAR - a[2]) / (b[2] - a[2]);
            out[n] = [a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]), NEAR];
            n += 1;
        }
    }
    (out, n)
}

/// ALFRED's openable classes (`gen/constants.py`, OPENABLE_CLASS_LIST).
const OPENABLE: [&str; 6] = ["Fridge", "Cabinet", "Microwave", "Drawer", "Safe", "Box"];

impl Renderer for ProxyRenderer {
    fn name(&self) -> &'static str {
        "proxy"
    }

    fn render_into(&self, scene: &Scene, cam: &Camera, rgb: bool, frame: &mut Frame) {
        frame.clear(rgb);
        let through: Vec<bool> = std::iter::once(false)
            .chain(
                scene
                    .objects
                    .iter()
                    .map(|o| OPENABLE.contains(&o.class.as_str())),
            )
            .collect();
        let mut z = Box::new([[0f32; SIZE]; 4]);
        let mut t = Target {
            instance: &mut frame.instance,
            inv_depth: &mut frame.inv_depth,
            rgb: frame.rgb.as_deref_mut(),
            through: &through,
            z: &mut z,
        };
        let light = [0.35, 0.85, 0.4];
        for (k, o) in scene.objects.iter().enumerate() {
            if o.hidden {
                continue;
            }
            let world = box_corners(o.center, o.half, o.yaw_deg);
            let cc: Vec<[f64; 3]> = world.iter().map(|p| cam.to_camera(*p)).collect();
            if cc.iter().all(|c| c[2] < NEAR) {
                continue;
            }
            // Quick reject: every corner beyond the same image side.
            let f = cam.f;
            let half = SIZE as f64 / 2.0;
            let outside =
                |test: &dyn Fn(&[f64; 3]) -> bool| cc.iter().all(|c| c[2] >= NEAR && test(c));
            if outside(&|c| f * c[0] / c[2] < -half)
                || outside(&|c| f * c[0] / c[2] > half)
                || outside(&|c| f * c[1] / c[2] < -half)
                || outside(&|c| f * c[1] / c[2] > half)
            {
                continue;
            }
            let base = match o.kind {
                Kind::Structure if o.class == "Floor" => [150, 140, 125],
                Kind::Structure => [200, 200, 205],
                Kind::Object => class_color(&o.class),
            };
            let (ys, yc) = o.yaw_deg.to_radians().sin_cos();
            let d = [
                cam.pos[0] - o.center[0],
                cam.pos[1] - o.center[1],
                cam.pos[2] - o.center[2],
            ];
            // The camera in the box's own frame: a face is seen only from its outer side.
            let local_cam = [d[0] * yc - d[2] * ys, d[1], d[0] * ys + d[2] * yc];
            let inside = (0..3).all(|a| local_cam[a].abs() <= o.half[a]);
            for (quad, axis, sign) in FACES {
                if !inside && sign * local_cam[axis] < o.half[axis] {
                    continue;
                }
                let color = if rgb {
                    let (s, c) = o.yaw_deg.to_radians().sin_cos();
                    let local = match axis {
                        0 => [c, 0.0, -s],
                        1 => [0.0, 1.0, 0.0],
                        _ => [s, 0.0, c],
                    };
                    let ndl = (sign
                        * (local[0] * light[0] + local[1] * light[1] + local[2] * light[2]))
                        .abs();
                    let k = 0.45 + 0.55 * ndl;
                    [
                        (base[0] as f64 * k) as u8,
                        (base[1] as f64 * k) as u8,
                        (base[2] as f64 * k) as u8,
                    ]
                } else {
                    base
                };
                let (poly, n) = clip_near(&[cc[quad[0]], cc[quad[1]], cc[quad[2]], cc[quad[3]]]);
                let over = o.container.map_or(0, |c| c as u32 + 1);
                for i in 1..n.saturating_sub(1) {
                    raster(
                        cam,
                        [poly[0], poly[i], poly[i + 1]],
                        k as u32 + 1,
                        over,
                        color,
                        &mut t,
                    );
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::SceneObject;

    fn cube(center: [f64; 3], half: f64) -> SceneObject {
        SceneObject {
            id: "Box|+00.00|+00.00|+02.00".into(),
            class: "Box".into(),
            center,
            half: [half; 3],
            yaw_deg: 0.0,
            kind: Kind::Object,
            container: None,
            hidden: false,
            asset: None,
        }
    }

    #[test]
    fn a_cube_ahead_covers_its_projection() {
        // A 0.5 m cube 2 m ahead at camera height: its front face at z = 1.75
        // spans f * 0.25 / 1.75 = 37.1 px each side of the centre.
        let scene = Scene {
            objects: vec![cube([0.0, 1.575, 2.0], 0.25)],
            atlas: None,
        };
        let cam = Camera::new(0.0, 0.9, 0.0, 0.0, 0.0);
        let fr = ProxyRenderer.render(&scene, &cam, true);
        let covered: Vec<usize> = (0..SIZE * SIZE).filter(|&i| fr.instance[i] == 1).collect();
        let xs: Vec<usize> = covered.iter().map(|i| i % SIZE).collect();
        let (x1, x2) = (*xs.iter().min().unwrap(), *xs.iter().max().unwrap());
        let half = cam.f * 0.25 / 1.75;
        assert!((x1 as f64 - (150.0 - half)).abs() <= 1.0, "{x1}");
        assert!((x2 as f64 + 1.0 - (150.0 + half)).abs() <= 1.0, "{x2}");
        assert!((fr.depth_at(150 * SIZE + 150) - 1.75).abs() < 1e-4);
        assert!(fr.rgb.unwrap()[3 * (150 * SIZE + 150)] > 0);
    }

    #[test]
    fn nearer_boxes_win_and_behind_is_empty() {
        let scene = Scene {
            objects: vec![cube([0.0, 1.575, 3.0], 0.25), cube([0.0, 1.575, 2.0], 0.1)],
            atlas: None,
        };
        let cam = Camera::new(0.0, 0.9, 0.0, 0.0, 0.0);
        let fr = ProxyRenderer.render(&scene, &cam, false);
        assert_eq!(fr.instance[150 * SIZE + 150], 2);
        let back = Camera::new(0.0, 0.9, 0.0, 180.0, 0.0);
        let fr = ProxyRenderer.render(&scene, &back, false);
        assert!(fr.instance.iter().all(|&i| i == 0));
        // Standing inside a box: the near-plane clip keeps the far faces.
        let inside = Scene {
            objects: vec![cube([0.0, 1.575, 0.0], 1.0)],
            atlas: None,
        };
        let fr = ProxyRenderer.render(&inside, &cam, false);
        assert_eq!(fr.instance[150 * SIZE + 150], 1);
    }

    #[test]
    fn contents_show_through_openable_receptacles_only() {
        // A cabinet (its open door's box) 1.5 m ahead, a drawer in front of
        // it, and behind both a bowl in the cabinet and a mug in nothing.
        let with = |class: &str, center, half, container| SceneObject {
            id: format!("{class}|+00.00|+00.00|+00.00"),
            class: class.into(),
            container,
            ..cube(center, half)
        };
        let scene = Scene {
            objects: vec![
                with("Cabinet", [0.0, 1.575, 1.5], 0.3, None),
                with("Drawer", [0.0, 1.575, 1.0], 0.4, None),
                with("Bowl", [-0.05, 1.575, 1.6], 0.04, Some(0)),
                with("Mug", [0.1, 1.575, 1.6], 0.04, None),
            ],
            atlas: None,
        };
        let cam = Camera::new(0.0, 0.9, 0.0, 0.0, 0.0);
        let fr = ProxyRenderer.render(&scene, &cam, false);
        let at = |x: f64, z: f64| {
            let (u, v) = cam.project([x, 1.575, z]).unwrap();
            fr.instance[v as usize * SIZE + u as usize]
        };
        assert_eq!(
            at(-0.05, 1.6),
            3,
            "the bowl, over the drawer and the cabinet"
        );
        assert_eq!(at(0.1, 1.6), 2, "the mug stays behind the drawer");
        // A box that is not openable (a counter) still hides the contents.
        let mut hidden = scene.clone();
        hidden.objects[1] = with("CounterTop", [0.0, 1.575, 1.0], 0.4, None);
        let fr = ProxyRenderer.render(&hidden, &cam, false);
        let (u, v) = cam.project([-0.05, 1.575, 1.6]).unwrap();
        assert_eq!(fr.instance[v as usize * SIZE + u as usize], 2);
    }
}
