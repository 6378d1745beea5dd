//! Fitting the proxy's box sizes from ALFRED's own interaction boxes, and
//! measuring the proxy's fidelity against THOR's boxes (SPEC section 4).
//!
//! Every interaction action stores THOR's box of its target at a known
//! agent pose, and the target's position is in its object id, so the box's
//! pixel size times the target's depth over the focal length is a metric
//! size. The table holds the median per class.

use std::collections::{BTreeMap, HashSet};

use crate::alfred::object_id::parse_object_id;
use crate::alfred::traj::Episode;
use crate::detect::{Detection, Detector};
use crate::geometry::{Action, Camera, Pose};
use crate::render::sizes::{median, SizeTable};
use crate::render::Renderer;
use crate::replay::replay;
use crate::scene::{class_of, Scene};

/// Version of the fitting method, recorded in the table.
pub const FIT_VERSION: u32 = 2;

/// The camera of view `view` (0..7, 45 degrees apart) at a pose.
pub fn view_camera(pose: &Pose, y_agent: f64, view: u8) -> Camera {
    let rot = (pose.rotation as f64 + 45.0 * view as f64) % 360.0;
    Camera::new(pose.x(), y_agent, pose.z(), rot, pose.horizon as f64)
}

/// The interaction target whose box ALFRED stores: the receptacle for
/// PutObject, otherwise the object.
pub fn target_of(ep: &Episode, i: &crate::alfred::traj::Interaction) -> Option<String> {
    if ep.low[i.t].action == Action::PutObject {
        i.receptacle_id.clone()
    } else {
        i.object_id.clone()
    }
}

/// Samples of one class: metric widths and heights from boxes inside the
/// image, the same from boxes cut by its border (lower bounds), and the
/// height of the box centre above the id position.
#[derive(Debug, Clone, Default)]
pub struct ClassSamples {
    /// Widths of whole boxes.
    pub w: Vec<f64>,
    /// Heights of whole boxes.
    pub h: Vec<f64>,
    /// Widths of border-cut boxes.
    pub w_cut: Vec<f64>,
    /// Heights of border-cut boxes.
    pub h_cut: Vec<f64>,
    /// Centre height above the id position (whole boxes).
    pub dy: Vec<f64>,
}

/// Metric size samples per class from one episode.
pub fn size_samples(ep: &Episode, out: &mut BTreeMap<String, ClassSamples>) {
    let (poses, _) = replay(ep);
    for it in &ep.interactions {
        let (Some(bbox), Some(target)) = (it.bbox, target_of(ep, it)) else {
            continue;
        };
        let Some((_, x, y, z)) = parse_object_id(&target) else {
            continue;
        };
        let [x1, y1, x2, y2] = bbox;
        if x2 < x1 || y2 < y1 {
            continue;
        }
        let cam = view_camera(&poses[it.t], ep.init_y, 0);
        let c = cam.to_camera([x, y, z]);
        if c[2] < 0.2 {
            continue;
        }
        let e = out.entry(class_of(&target)).or_default();
        let w = (x2 - x1 + 1) as f64 * c[2] / cam.f;
        let h = (y2 - y1 + 1) as f64 * c[2] / cam.f;
        // Boxes cut by the image border understate the size.
        if x1 <= 0 || y1 <= 0 || x2 >= 299 || y2 >= 299 {
            e.w_cut.push(w);
            e.h_cut.push(h);
            continue;
        }
        e.w.push(w);
        e.h.push(h);
        // Centre of the box above the projected position, in metres at that
        // depth, along the camera's up axis (close to vertical at ALFRED's horizons).
        let (_, v_pos) = cam.project_camera(c);
        let v_centre = (y1 + y2 + 1) as f64 / 2.0;
        e.dy.push((v_pos - v_centre) * c[2] / cam.f);
    }
}

/// The table from the samples: median width and height per class (depth =
/// width) from whole boxes; a class with fewer than `min_samples` whole
/// boxes uses the median of all its boxes (cut ones are lower bounds, so
/// this leans small) when it has `min_samples` in all, else the default.
pub fn fit(
    samples: BTreeMap<String, ClassSamples>,
    min_samples: usize,
    source: String,
) -> SizeTable {
    let r = |v: f64| (v * 1000.0).round() / 1000.0;
    let mut classes = BTreeMap::new();
    let mut offsets = BTreeMap::new();
    let (mut all_w, mut all_h) = (Vec::new(), Vec::new());
    for (class, mut s) in samples {
        let (mut w, mut h) = if s.w.len() >= min_samples {
            (s.w.clone(), s.h.clone())
        } else {
            (
                s.w.iter().chain(&s.w_cut).copied().collect(),
                s.h.iter().chain(&s.h_cut).copied().collect::<Vec<_>>(),
            )
        };
        if w.len() < min_samples {
            continue;
        }
        let (mw, mh) = (median(&mut w), median(&mut h));
        all_w.push(mw);
        all_h.push(mh);
        classes.insert(class.clone(), [r(mw), r(mh), r(mw)]);
        if s.dy.len() >= min_samples {
            offsets.insert(class, r(median(&mut s.dy)));
        }
    }
    let default = if all_w.is_empty() {
        [0.3, 0.3, 0.3]
    } else {
        let (w, h) = (median(&mut all_w), median(&mut all_h));
        [r(w), r(h), r(w)]
    };
    SizeTable {
        version: FIT_VERSION,
        source,
        default,
        classes,
        offsets,
    }
}

/// One refinement pass: renders the fitted boxes at the fit split's
/// interaction frames and divides each class's width (and depth) and height
/// by the median ratio of the proxy's box to THOR's. A box drawn in 3-D
/// shows its top face as well as its front, so sizes read straight off
/// THOR's 2-D boxes draw too large; this is measured, not assumed. Only
/// boxes clear of the image border on both sides count; ratios are clamped
/// to [0.5, 2] per pass; surfaces and basins (drawn as slabs) keep their
/// height.
pub fn refine(mut table: SizeTable, samples: &[FidelitySample], min_samples: usize) -> SizeTable {
    let clear = |b: [i32; 4]| b[0] > 0 && b[1] > 0 && b[2] < 299 && b[3] < 299;
    let mut ratios: BTreeMap<&str, (Vec<f64>, Vec<f64>)> = BTreeMap::new();
    for s in samples {
        let Some(p) = s.proxy else { continue };
        if !clear(p) || !clear(s.thor) {
            continue;
        }
        let dim = |b: [i32; 4]| (((b[2] - b[0] + 1) as f64), ((b[3] - b[1] + 1) as f64));
        let ((pw, ph), (tw, th)) = (dim(p), dim(s.thor));
        let e = ratios.entry(&s.class).or_default();
        e.0.push(pw / tw);
        e.1.push(ph / th);
    }
    let r = |v: f64| (v * 1000.0).round() / 1000.0;
    for (class, (mut rw, mut rh)) in ratios {
        if rw.len() < min_samples {
            continue;
        }
        let Some(size) = table.classes.get_mut(class) else {
            continue;
        };
        let kw = median(&mut rw).clamp(0.5, 2.0);
        let kh = median(&mut rh).clamp(0.5, 2.0);
        size[0] = r(size[0] / kw);
        size[2] = r(size[2] / kw);
        let slab = crate::scene::SURFACES.contains(&class) || crate::scene::BASINS.contains(&class);
        if !slab {
            size[1] = r(size[1] / kh);
        }
    }
    table
}

/// One fidelity measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct FidelitySample {
    /// Target class.
    pub class: String,
    /// IoU of the proxy box with THOR's (0 when not detected).
    pub iou: f64,
    /// The proxy box centre lies inside THOR's box.
    pub centre_inside: bool,
    /// The proxy detected the target at all.
    pub detected: bool,
    /// The episode, step and target id.
    pub place: (String, usize, String),
    /// THOR's stored box.
    pub thor: [i32; 4],
    /// The proxy's box of the target, if detected.
    pub proxy: Option<[i32; 4]>,
}

impl FidelitySample {
    /// A CSV line: task_id,t,target,class,thor x1..y2,proxy x1..y2,iou,centre_inside.
    pub fn csv_line(&self) -> String {
        let b = |r: [i32; 4]| format!("{},{},{},{}", r[0], r[1], r[2], r[3]);
        format!(
            "{},{},{},{},{},{},{:.4},{}\n",
            self.place.0,
            self.place.1,
            self.place.2,
            self.class,
            b(self.thor),
            self.proxy.map_or(",,,".to_string(), b),
            self.iou,
            self.centre_inside
        )
    }

    /// The CSV header of [`FidelitySample::csv_line`].
    pub const CSV_HEADER: &'static str =
        "task_id,t,target,class,thor_x1,thor_y1,thor_x2,thor_y2,proxy_x1,proxy_y1,proxy_x2,proxy_y2,iou,centre_inside\n";
}

/// IoU of two boxes with inclusive pixel corners.
pub fn iou(a: [i32; 4], b: [i32; 4]) -> f64 {
    let area = |r: [i32; 4]| ((r[2] - r[0] + 1).max(0) * (r[3] - r[1] + 1).max(0)) as f64;
    let inter = [
        a[0].max(b[0]),
        a[1].max(b[1]),
        a[2].min(b[2]),
        a[3].min(b[3]),
    ];
    let i = if inter[2] < inter[0] || inter[3] < inter[1] {
        0.0
    } else {
        area(inter)
    };
    let u = area(a) + area(b) - i;
    if u > 0.0 {
        i / u
    } else {
        0.0
    }
}

/// SPEC's fidelity protocol for one episode: the first interaction with each
/// target (no `Sliced` in its id, not picked up earlier), the proxy's view-0
/// detection of that id at that step against ALFRED's stored box.
pub fn fidelity_samples(
    ep: &Episode,
    scene: &Scene,
    renderer: &dyn Renderer,
    detector: &dyn Detector,
) -> Vec<FidelitySample> {
    let (poses, _) = replay(ep);
    let mut seen: HashSet<String> = HashSet::new();
    let mut picked: HashSet<String> = HashSet::new();
    let mut out = Vec::new();
    for it in &ep.interactions {
        let target = target_of(ep, it);
        let first = target.as_ref().is_some_and(|t| !seen.contains(t));
        if let Some(t) = &target {
            seen.insert(t.clone());
        }
        if let (true, Some(t), Some(bbox)) = (first, &target, it.bbox) {
            if !t.contains("Sliced") && !picked.contains(t) {
                let cam = view_camera(&poses[it.t], ep.init_y, 0);
                let frame = renderer.render(scene, &cam, false);
                let dets = detector.detect(scene, &frame);
                let found: Option<&Detection> = dets.iter().find(|d| &d.object_id == t);
                let sample = match found {
                    Some(d) => {
                        let p = [d.x1 as i32, d.y1 as i32, d.x2 as i32, d.y2 as i32];
                        let (cx, cy) = (
                            (p[0] + p[2] + 1) as f64 / 2.0,
                            (p[1] + p[3] + 1) as f64 / 2.0,
                        );
                        let inside = cx >= bbox[0] as f64
                            && cx <= (bbox[2] + 1) as f64
                            && cy >= bbox[1] as f64
                            && cy <= (bbox[3] + 1) as f64;
                        FidelitySample {
                            class: class_of(t),
                            iou: iou(p, bbox),
                            centre_inside: inside,
                            detected: true,
                            place: (ep.task_id.clone(), it.t, t.clone()),
                            thor: bbox,
                            proxy: Some(p),
                        }
                    }
                    None => FidelitySample {
                        class: class_of(t),
                        iou: 0.0,
                        centre_inside: false,
                        detected: false,
                        place: (ep.task_id.clone(), it.t, t.clone()),
                        thor: bbox,
                        proxy: None,
                    },
                };
                out.push(sample);
            }
        }
        if ep.low[it.t].action == Action::PickupObject {
            if let Some(o) = &it.object_id {
                picked.insert(o.clone());
            }
        }
    }
    out
}

/// The fidelity report as Markdown: overall, then per class.
pub fn fidelity_markdown(samples: &[FidelitySample], split: &str) -> String {
    let mut by: BTreeMap<&str, Vec<&FidelitySample>> = BTreeMap::new();
    for s in samples {
        by.entry(&s.class).or_default().push(s);
    }
    let line = |name: &str, v: &[&FidelitySample]| {
        let n = v.len().max(1) as f64;
        let mut ious: Vec<f64> = v.iter().map(|s| s.iou).collect();
        let med = if ious.is_empty() {
            0.0
        } else {
            median(&mut ious)
        };
        format!(
            "| {name} | {} | {:.1} | {:.1} | {:.3} |\n",
            v.len(),
            100.0 * v.iter().filter(|s| s.detected).count() as f64 / n,
            100.0 * v.iter().filter(|s| s.centre_inside).count() as f64 / n,
            med
        )
    };
    let all: Vec<&FidelitySample> = samples.iter().collect();
    let mut md = format!(
        "# Proxy fidelity on {split}\n\nFirst interaction with each target (SPEC 4), proxy view 0 vs THOR's stored box.\n\n\
         | class | targets | detected % | centre inside % | median IoU |\n|---|---|---|---|---|\n"
    );
    md += &line("**all**", &all);
    for (class, v) in &by {
        md += &line(class, v);
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(class: &str, thor: [i32; 4], proxy: [i32; 4]) -> FidelitySample {
        FidelitySample {
            class: class.into(),
            iou: iou(thor, proxy),
            centre_inside: true,
            detected: true,
            place: ("t".into(), 0, class.into()),
            thor,
            proxy: Some(proxy),
        }
    }

    #[test]
    fn refinement_divides_sizes_by_the_drawn_to_thor_ratio() {
        let mut table = SizeTable {
            version: FIT_VERSION,
            source: String::new(),
            default: [0.3, 0.3, 0.3],
            classes: BTreeMap::from([
                ("Mug".to_string(), [0.2, 0.3, 0.2]),
                ("CounterTop".to_string(), [1.0, 0.06, 1.0]),
            ]),
            offsets: BTreeMap::new(),
        };
        // Proxy boxes twice as wide and 1.5 times as tall as THOR's; one
        // border-cut sample that would say otherwise is ignored.
        let mut v = vec![sample("Mug", [100, 100, 109, 119], [95, 95, 114, 124]); 3];
        v.push(sample("Mug", [0, 100, 9, 119], [0, 100, 99, 299]));
        v.extend(vec![
            sample(
                "CounterTop",
                [50, 50, 99, 69],
                [25, 40, 124, 79]
            );
            3
        ]);
        table = refine(table, &v, 3);
        assert_eq!(table.classes["Mug"], [0.1, 0.2, 0.1]);
        // A surface keeps its slab height.
        assert_eq!(table.classes["CounterTop"], [0.5, 0.06, 0.5]);
        // Too few samples: unchanged.
        let t2 = refine(table.clone(), &v[..2], 3);
        assert_eq!(t2.classes["Mug"], [0.1, 0.2, 0.1]);
    }

    #[test]
    fn iou_of_inclusive_boxes() {
        assert_eq!(iou([0, 0, 9, 9], [0, 0, 9, 9]), 1.0);
        // 10x10 and its right half: 50 / 100.
        assert_eq!(iou([0, 0, 9, 9], [5, 0, 9, 9]), 0.5);
        assert_eq!(iou([0, 0, 9, 9], [10, 10, 19, 19]), 0.0);
        // Sharing one pixel column: 10 / (100 + 100 - 10).
        assert!((iou([0, 0, 9, 9], [9, 0, 18, 9]) - 10.0 / 190.0).abs() < 1e-12);
    }
}
