//! Spatial tokens (contract §4): a detected box in view p placed in
//! panoramic, agent-body coordinates.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, AsArray, FixedSizeListArray, Float32Array, Int8Array, ListArray, StringArray,
    StructArray,
};
use arrow::buffer::OffsetBuffer;
use arrow::datatypes::{Int16Type, Int32Type, Int8Type};

use crate::detect::Detection;
use crate::geometry::FOV_DEG;
use crate::io::shard::Shard;
use crate::io::IoError;

/// One spatial token.
#[derive(Debug, Clone, PartialEq)]
pub struct Token {
    /// THOR objectType.
    pub class: String,
    /// Panorama view 0..7.
    pub view: i8,
    /// Normalised box centre x in [0, 1].
    pub cx: f32,
    /// Normalised box centre y in [0, 1].
    pub cy: f32,
    /// Normalised box width.
    pub w: f32,
    /// Normalised box height.
    pub h: f32,
    /// Horizontal angle in the agent-body frame, degrees.
    pub theta_deg: f32,
    /// Vertical angle relative to the centre of the horizon range, degrees.
    pub phi_deg: f32,
    /// `[sin theta, cos theta, sin phi, w, h]`.
    pub vec: [f32; 5],
}

/// The token of a box in view `view` seen at camera horizon `horizon`.
/// A box with inclusive corners x1..x2 covers the span [x1, x2 + 1).
pub fn token(d: &Detection, view: u8, horizon: i32) -> Token {
    let (x1, y1, x2, y2) = (d.x1 as f64, d.y1 as f64, d.x2 as f64, d.y2 as f64);
    let cx = (x1 + x2 + 1.0) / 600.0;
    let cy = (y1 + y2 + 1.0) / 600.0;
    let w = (x2 - x1 + 1.0) / 300.0;
    let h = (y2 - y1 + 1.0) / 300.0;
    let t = (FOV_DEG / 2.0).to_radians().tan();
    let theta = (2.0 * (cx - 0.5) * t).atan().to_degrees() + 45.0 * view as f64;
    let delta = 15.0 - horizon as f64;
    let phi = (2.0 * (0.5 - cy) * t).atan().to_degrees() + delta;
    let (st, ct) = theta.to_radians().sin_cos();
    Token {
        class: d.class.clone(),
        view: view as i8,
        cx: cx as f32,
        cy: cy as f32,
        w: w as f32,
        h: h as f32,
        theta_deg: theta as f32,
        phi_deg: phi as f32,
        vec: [
            st as f32,
            ct as f32,
            phi.to_radians().sin() as f32,
            w as f32,
            h as f32,
        ],
    }
}

/// A detection as kept in memory for the join: the box, its view and the
/// camera horizon (12 bytes and a class index).
#[derive(Debug, Clone, Copy, PartialEq)]
struct CompactDet {
    class: u32,
    view: i8,
    horizon: i8,
    bbox: [i16; 4],
}

/// Every detection of a `panoramas` folder, by (task_id, t).
#[derive(Debug, Default)]
pub struct PanoramaIndex {
    classes: Vec<String>,
    by_step: HashMap<String, HashMap<i32, Vec<CompactDet>>>,
}

impl PanoramaIndex {
    /// Reads every shard of `dir` (the `OUT/panoramas` folder).
    pub fn load(dir: &Path) -> Result<PanoramaIndex, IoError> {
        Self::load_shard(dir, None)
    }

    /// Reads `dir`; with a shard, only that shard's files when there are any
    /// (the other shards' files may be replaced while this one reads).
    pub fn load_shard(dir: &Path, shard: Option<Shard>) -> Result<PanoramaIndex, IoError> {
        use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
        let mut files: Vec<_> = std::fs::read_dir(dir)
            .map_err(|e| IoError::file(dir, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "parquet"))
            .collect();
        files.sort();
        if let Some(sh) = shard {
            let mine = |p: &std::path::PathBuf| {
                p.file_name()
                    .and_then(|n| Shard::of_file_name(&n.to_string_lossy()))
                    == Some(sh)
            };
            if files.iter().any(mine) {
                files.retain(mine);
            }
        }
        if files.is_empty() {
            return Err(IoError::Other {
                path: dir.into(),
                message: "no .parquet files: --panoramas takes the folder `alfred-prep \
                          panoramas` writes, usually OUT/panoramas"
                    .into(),
            });
        }
        let mut idx = PanoramaIndex::default();
        let mut class_ids: HashMap<String, u32> = HashMap::new();
        for path in files {
            let f = std::fs::File::open(&path).map_err(|e| IoError::file(&path, e))?;
            let reader = ParquetRecordBatchReaderBuilder::try_new(f)
                .and_then(|b| b.build())
                .map_err(|e| IoError::parquet(&path, e))?;
            for batch in reader {
                let batch = batch.map_err(|e| IoError::parquet(&path, e.into()))?;
                let col = |n: &str| {
                    batch
                        .column_by_name(n)
                        .cloned()
                        .ok_or_else(|| IoError::Other {
                            path: path.clone(),
                            message: format!(
                                "not a panoramas table (no column {n}): --panoramas takes the \
                                 folder `alfred-prep panoramas` writes, usually OUT/panoramas"
                            ),
                        })
                };
                let (task, t, view, hor, dets) = (
                    col("task_id")?,
                    col("t")?,
                    col("view")?,
                    col("horizon")?,
                    col("detections")?,
                );
                let (task, t, view, hor) = (
                    task.as_string::<i32>(),
                    t.as_primitive::<Int32Type>(),
                    view.as_primitive::<Int8Type>(),
                    hor.as_primitive::<Int32Type>(),
                );
                let dets = dets.as_list::<i32>();
                for row in 0..batch.num_rows() {
                    let d = dets.value(row);
                    let d = d.as_struct();
                    let cls = d
                        .column_by_name("class")
                        .map(|c| c.as_string::<i32>().clone());
                    let bx: Vec<_> = ["x1", "y1", "x2", "y2"]
                        .iter()
                        .filter_map(|n| {
                            d.column_by_name(n)
                                .map(|c| c.as_primitive::<Int16Type>().clone())
                        })
                        .collect();
                    let (Some(cls), 4) = (cls, bx.len()) else {
                        return Err(IoError::Other {
                            path: path.clone(),
                            message: "detections lack class or box columns".into(),
                        });
                    };
                    let entry = idx
                        .by_step
                        .entry(task.value(row).to_string())
                        .or_default()
                        .entry(t.value(row))
                        .or_default();
                    for k in 0..d.len() {
                        let name = cls.value(k);
                        let next = class_ids.len() as u32;
                        let c = *class_ids.entry(name.to_string()).or_insert_with(|| {
                            idx.classes.push(name.to_string());
                            next
                        });
                        entry.push(CompactDet {
                            class: c,
                            view: view.value(row),
                            horizon: hor.value(row) as i8,
                            bbox: [
                                bx[0].value(k),
                                bx[1].value(k),
                                bx[2].value(k),
                                bx[3].value(k),
                            ],
                        });
                    }
                }
            }
        }
        Ok(idx)
    }

    /// The tokens of a step, in view order then detection order, or `None`
    /// when the folder has no panorama for it.
    pub fn tokens(&self, task_id: &str, t: i32) -> Option<Vec<Token>> {
        let dets = self.by_step.get(task_id)?.get(&t)?;
        Some(
            dets.iter()
                .map(|d| {
                    let det = Detection {
                        object_id: String::new(),
                        class: self.classes[d.class as usize].clone(),
                        x1: d.bbox[0],
                        y1: d.bbox[1],
                        x2: d.bbox[2],
                        y2: d.bbox[3],
                        pixels: 0,
                        score: 1.0,
                    };
                    token(&det, d.view as u8, d.horizon as i32)
                })
                .collect(),
        )
    }

    /// Whether the folder has any panorama of this episode.
    pub fn has_episode(&self, task_id: &str) -> bool {
        self.by_step.contains_key(task_id)
    }
}

/// The `tokens` column from one token list per row.
pub fn tokens_column(rows: &[Vec<Token>]) -> ArrayRef {
    let all: Vec<&Token> = rows.iter().flatten().collect();
    let f = |get: fn(&Token) -> f32| {
        Arc::new(Float32Array::from_iter_values(all.iter().map(|t| get(t)))) as ArrayRef
    };
    let vecs = vec_array(all.iter().copied());
    let children: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(
            all.iter().map(|t| t.class.as_str()),
        )),
        Arc::new(Int8Array::from_iter_values(all.iter().map(|t| t.view))),
        f(|t| t.cx),
        f(|t| t.cy),
        f(|t| t.w),
        f(|t| t.h),
        f(|t| t.theta_deg),
        f(|t| t.phi_deg),
        Arc::new(vecs),
    ];
    let structs = StructArray::new(crate::schema::token_fields(), children, None);
    Arc::new(ListArray::new(
        crate::schema::token_item(),
        OffsetBuffer::from_lengths(rows.iter().map(Vec::len)),
        Arc::new(structs),
        None,
    ))
}

/// The tokens' 5-vectors as one fixed-size-list array.
fn vec_array<'a>(tokens: impl Iterator<Item = &'a Token>) -> FixedSizeListArray {
    let item = Arc::new(arrow::datatypes::Field::new(
        "item",
        arrow::datatypes::DataType::Float32,
        false,
    ));
    let values = Float32Array::from_iter_values(tokens.flat_map(|t| t.vec));
    FixedSizeListArray::new(item, 5, Arc::new(values), None)
}

/// The tensor-friendly twins of [`tokens_column`]: `token_vec`
/// (list of 5-vectors), `token_class_id` (list of vocabulary ids) and
/// `token_view` (list of view indices), in [`crate::schema::token_tensor_fields`]'s order.
pub fn token_tensor_columns<'a>(rows: impl Iterator<Item = &'a [Token]> + Clone) -> Vec<ArrayRef> {
    let fields = crate::schema::token_tensor_fields();
    let item = |i: usize| match fields[i].data_type() {
        arrow::datatypes::DataType::List(f) => f.clone(),
        _ => unreachable!("token tensor columns are lists"),
    };
    let offsets = || OffsetBuffer::from_lengths(rows.clone().map(<[Token]>::len));
    let all = || rows.clone().flatten();
    let vecs = vec_array(all());
    let vocab = crate::scene::classes::vocabulary();
    let ids = arrow::array::Int16Array::from_iter_values(all().map(|t| vocab.id(&t.class)));
    let views = Int8Array::from_iter_values(all().map(|t| t.view));
    vec![
        Arc::new(ListArray::new(item(0), offsets(), Arc::new(vecs), None)),
        Arc::new(ListArray::new(item(1), offsets(), Arc::new(ids), None)),
        Arc::new(ListArray::new(item(2), offsets(), Arc::new(views), None)),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(x1: i16, y1: i16, x2: i16, y2: i16) -> Detection {
        Detection {
            object_id: "Mug|+00.00|+00.00|+00.00".into(),
            class: "Mug".into(),
            x1,
            y1,
            x2,
            y2,
            pixels: 100,
            score: 1.0,
        }
    }

    #[test]
    fn centred_box_in_view_two_is_ninety_degrees_right() {
        // Pixels 140..159 span [140, 160): centre exactly 150 -> cx = 0.5.
        let t = token(&det(140, 140, 159, 159), 2, 15);
        assert_eq!(t.cx, 0.5);
        assert!((t.theta_deg - 90.0).abs() < 1e-5);
        assert!(t.phi_deg.abs() < 1e-5);
        assert!((t.vec[0] - 1.0).abs() < 1e-6 && t.vec[1].abs() < 1e-6);
        assert!((t.w - 20.0 / 300.0).abs() < 1e-7);
    }

    #[test]
    fn edges_of_the_view_are_thirty_degrees_off() {
        // A box covering the whole right half: cx = 0.75 -> atan(0.5 tan 30).
        let t = token(&det(150, 0, 299, 299), 0, 30);
        let expect = (0.5 * 30f64.to_radians().tan()).atan().to_degrees();
        assert!((t.theta_deg as f64 - expect).abs() < 1e-4);
        // Looking down 30: delta = -15, a centred box is 15 degrees below.
        assert!((t.phi_deg + 15.0).abs() < 1e-5);
        assert!((t.vec[2] as f64 - (-15f64).to_radians().sin()).abs() < 1e-6);
        // The whole image: theta = 0 at view 0, w = h = 1.
        let all = token(&det(0, 0, 299, 299), 0, 15);
        assert_eq!((all.cx, all.w, all.h), (0.5, 1.0, 1.0));
    }
}
