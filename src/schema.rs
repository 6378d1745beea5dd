//! The Arrow schema of every output table, defined once. `alfred-prep
//! schema --out schemas/` writes them as JSON; a test fails when the
//! checked-in files drift from the code.

use std::collections::HashMap;
use std::sync::Arc;

use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use serde_json::{json, Value};

use crate::io::parquet::SCHEMA_VERSION_KEY;

/// Version of the table layouts; bumped when a column changes.
pub const SCHEMA_VERSION: &str = "3";

/// Builds a schema (or field) once per process and hands out clones of the
/// `Arc`: the stages ask for it per episode.
macro_rules! once {
    ($t:ty, $e:expr) => {{
        static CELL: std::sync::LazyLock<$t> = std::sync::LazyLock::new(|| $e);
        CELL.clone()
    }};
}

fn with_version(fields: Vec<Field>) -> SchemaRef {
    Arc::new(Schema::new(fields).with_metadata(HashMap::from([(
        SCHEMA_VERSION_KEY.to_string(),
        SCHEMA_VERSION.to_string(),
    )])))
}

/// A batch of `table` from its columns in schema order. Columns that do not
/// match the schema (count, type, nullability) are an error naming the
/// table, never a panic; every table's builder is exercised by the tests.
pub fn batch(
    table: &str,
    schema: SchemaRef,
    cols: Vec<arrow::array::ArrayRef>,
) -> Result<arrow::array::RecordBatch, crate::io::IoError> {
    arrow::array::RecordBatch::try_new(schema, cols).map_err(|e| crate::io::IoError::Schema {
        table: table.to_string(),
        message: e.to_string(),
    })
}

/// A Rust value that is one Arrow cell: its column's type and nullability
/// (`Option` is a nullable column), and how a column of such values is
/// built. A row type declared with `row_table!` gets its fields and its
/// columns from these, so its schema and its builder cannot disagree.
pub trait Cell {
    /// The column's Arrow type.
    const TYPE: DataType;
    /// Whether the column holds nulls.
    const NULLABLE: bool;
    /// A column of `values`.
    fn column<'a>(values: impl Iterator<Item = &'a Self>) -> arrow::array::ArrayRef
    where
        Self: 'a;
}

macro_rules! cell {
    ($t:ty, $dt:expr, $array:ty, $get:expr, $opt_get:expr) => {
        impl Cell for $t {
            const TYPE: DataType = $dt;
            const NULLABLE: bool = false;
            fn column<'a>(values: impl Iterator<Item = &'a Self>) -> arrow::array::ArrayRef
            where
                Self: 'a,
            {
                Arc::new(<$array>::from_iter(values.map($get).map(Some)))
            }
        }
        impl Cell for Option<$t> {
            const TYPE: DataType = $dt;
            const NULLABLE: bool = true;
            fn column<'a>(values: impl Iterator<Item = &'a Self>) -> arrow::array::ArrayRef
            where
                Self: 'a,
            {
                Arc::new(<$array>::from_iter(values.map($opt_get)))
            }
        }
    };
}

cell!(
    String,
    DataType::Utf8,
    arrow::array::StringArray,
    |v: &String| v.as_str(),
    |v: &Option<String>| v.as_deref()
);
cell!(
    &str,
    DataType::Utf8,
    arrow::array::StringArray,
    |v: &&str| *v,
    |v: &Option<&str>| *v
);
cell!(
    i32,
    DataType::Int32,
    arrow::array::Int32Array,
    |v: &i32| *v,
    |v: &Option<i32>| *v
);
cell!(
    bool,
    DataType::Boolean,
    arrow::array::BooleanArray,
    |v: &bool| *v,
    |v: &Option<bool>| *v
);
cell!(
    f64,
    DataType::Float64,
    arrow::array::Float64Array,
    |v: &f64| *v,
    |v: &Option<f64>| *v
);

/// Declares a table's row type: a struct whose fields, in order, are the
/// table's columns (a field marked `[skip]` is carried, not written), with
/// `fields()` for the schema and `columns(rows)` for a batch.
macro_rules! row_table {
    (
        $(#[$m:meta])*
        pub struct $name:ident $(<$lt:lifetime>)? {
            $( $(#[$fm:meta])* $([$skip:ident])? pub $f:ident : $t:ty, )*
        }
    ) => {
        $(#[$m])*
        pub struct $name $(<$lt>)? {
            $( $(#[$fm])* pub $f: $t, )*
        }

        impl $(<$lt>)? $name $(<$lt>)? {
            /// The table's fields, in column order.
            #[allow(clippy::vec_init_then_push)]
            pub fn fields() -> Vec<Field> {
                let mut v = Vec::new();
                $( row_table!(@field v $($skip)? ; $f, $t); )*
                v
            }

            /// The columns of `rows`, in the order of the fields.
            #[allow(clippy::vec_init_then_push)]
            pub fn columns(rows: &[Self]) -> Vec<arrow::array::ArrayRef> {
                let mut v = Vec::new();
                $( row_table!(@column v rows $($skip)? ; $f, $t); )*
                v
            }
        }
    };
    (@field $v:ident ; $f:ident, $t:ty) => {
        $v.push(Field::new(stringify!($f), <$t as Cell>::TYPE, <$t as Cell>::NULLABLE));
    };
    (@field $v:ident skip ; $f:ident, $t:ty) => {};
    (@column $v:ident $rows:ident ; $f:ident, $t:ty) => {
        $v.push(<$t as Cell>::column($rows.iter().map(|r| &r.$f)));
    };
    (@column $v:ident $rows:ident skip ; $f:ident, $t:ty) => {};
}

row_table! {
    /// One row of the `subgoals` table: a granular instruction example
    /// (borrowing its text from the episode).
    #[derive(Debug, Clone, Default, PartialEq)]
    pub struct SubgoalRow<'a> {
        /// Split folder.
        pub split: &'a str,
        /// Episode.
        pub task_id: &'a str,
        /// Annotation index.
        pub repeat_idx: i32,
        /// Subgoal index.
        pub high_idx: i32,
        /// The subgoal's `planner_action.action`.
        pub subgoal_type: &'a str,
        /// `high_descs[high_idx]`.
        pub instruction: &'a str,
        /// `high_descs[high_idx + 1]` (none after the last).
        pub next_instruction: Option<&'a str>,
        /// The annotation's goal statement.
        pub task_desc: &'a str,
        /// First low action of the subgoal.
        pub start_t: i32,
        /// One past its last low action.
        pub end_t: i32,
    }
}

row_table! {
    /// One row of the `episodes` table.
    #[derive(Debug, Clone, Default, PartialEq)]
    pub struct EpisodeRow {
        /// Split folder.
        pub split: String,
        /// `task_id`, or the trial folder name when the file could not tell.
        pub task_id: String,
        /// ALFRED task type.
        pub task_type: Option<String>,
        /// `scene.floor_plan`.
        pub floor_plan: Option<String>,
        /// Expert low actions.
        pub n_low: Option<i32>,
        /// Subgoals without the trailing End.
        pub n_subgoals: Option<i32>,
        /// Turk annotations.
        pub n_annotations: Option<i32>,
        /// Whether the plan ends with End.
        pub has_end: Option<bool>,
        /// Navigation subgoals ending away from the planner's location.
        pub location_mismatches: Option<i32>,
        /// `ok` or the skip reason.
        pub status: String,
    }
}

row_table! {
    /// One row of `per_unit.parquet`.
    #[derive(Debug, Clone, PartialEq, Default)]
    pub struct UnitScore {
        /// The rollout set's `--name`.
        pub name: String,
        /// Split of the episode.
        pub split: String,
        /// Episode.
        pub task_id: String,
        /// The episode's task type (for the per-task-type tables; not a
        /// column).
        [skip] pub task_type: String,
        /// Annotation index.
        pub repeat_idx: i32,
        /// `teacher_forced`, `subgoal` or `goal`.
        pub mode: String,
        /// Subgoal index (subgoal mode).
        pub subgoal_idx: Option<i32>,
        /// The subgoal's `planner_action.action`.
        pub subgoal_type: Option<String>,
        /// Success.
        pub success: Option<bool>,
        /// Path length: steps up to the success step (navigation), executed
        /// actions (goal mode and failures).
        pub pl: Option<i32>,
        /// The expert's low actions in the unit.
        pub expert_pl: Option<i32>,
        /// success x min(1, expert_pl / pl).
        pub spl: Option<f64>,
        /// Action F1 (teacher forced).
        pub f1: Option<f64>,
        /// Exact match (teacher forced).
        pub exact: Option<bool>,
        /// Goal conditions met (goal mode).
        pub gc_met: Option<i32>,
        /// Goal conditions in all (goal mode).
        pub gc_total: Option<i32>,
        /// `ok` or why the unit was left out of the metrics.
        pub status: String,
        /// The median over the unit's steps of the agent's goal-angle
        /// error in degrees, |wrap(atan2(goal_pred) - true angle)|, where
        /// the rollout gives `goal_pred` (from `navigate`).
        pub goal_err_deg: Option<f64>,
        /// Every step's error (for the split's median and mean; not a
        /// column).
        [skip] pub goal_errs: Vec<f64>,
    }
}

fn utf8(name: &str) -> Field {
    Field::new(name, DataType::Utf8, false)
}

fn int32(name: &str) -> Field {
    Field::new(name, DataType::Int32, false)
}

/// `steps`: one row per expert low action.
pub fn steps() -> SchemaRef {
    once!(SchemaRef, {
        with_version(vec![
            utf8("split"),
            utf8("task_id"),
            int32("t"),
            int32("high_idx"),
            utf8("subgoal_type"),
            utf8("action"),
            Field::new("x", DataType::Float64, false),
            Field::new("z", DataType::Float64, false),
            int32("rotation"),
            int32("horizon"),
            Field::new("is_nav", DataType::Boolean, false),
            Field::new("goal_sin", DataType::Float64, false),
            Field::new("goal_cos", DataType::Float64, false),
            Field::new("goal_dist", DataType::Float64, true),
            // The object the agent holds before this step (contract §4), or null.
            Field::new("held_object", DataType::Utf8, true),
        ])
    })
}

/// The struct of one spatial token in `steps.tokens`.
pub fn token_fields() -> arrow::datatypes::Fields {
    once!(arrow::datatypes::Fields, {
        let f32f = |n: &str| Field::new(n, DataType::Float32, false);
        arrow::datatypes::Fields::from(vec![
            utf8("class"),
            Field::new("view", DataType::Int8, false),
            f32f("cx"),
            f32f("cy"),
            f32f("w"),
            f32f("h"),
            f32f("theta_deg"),
            f32f("phi_deg"),
            Field::new(
                "vec",
                DataType::FixedSizeList(Arc::new(Field::new("item", DataType::Float32, false)), 5),
                false,
            ),
        ])
    })
}

/// The list item field of `steps.tokens`.
pub fn token_item() -> Arc<Field> {
    once!(Arc<Field>, {
        Arc::new(Field::new("item", DataType::Struct(token_fields()), false))
    })
}

/// The tensor-friendly token columns (schema version 3): per row a list of
/// `[N, 5]` vectors, `N` class ids and `N` view indices, in the order of
/// `tokens`.
pub fn token_tensor_fields() -> Vec<Field> {
    let vec5 = DataType::FixedSizeList(Arc::new(Field::new("item", DataType::Float32, false)), 5);
    let list = |name: &str, item: DataType| {
        Field::new(
            name,
            DataType::List(Arc::new(Field::new("item", item, false))),
            false,
        )
    };
    vec![
        list("token_vec", vec5),
        list("token_class_id", DataType::Int16),
        list("token_view", DataType::Int8),
    ]
}

/// `steps` with the `tokens` column and its tensor-friendly twins
/// (`labels --panoramas`).
pub fn steps_with_tokens() -> SchemaRef {
    once!(SchemaRef, {
        let base = steps();
        let mut fields: Vec<Field> = base.fields().iter().map(|f| f.as_ref().clone()).collect();
        fields.push(Field::new("tokens", DataType::List(token_item()), false));
        fields.extend(token_tensor_fields());
        with_version(fields)
    })
}

/// `examples` (`labels --panoramas`): one row per (navigation step,
/// annotation with subgoal rows) — everything a trainer reads, in one table.
pub fn examples() -> SchemaRef {
    once!(SchemaRef, {
        let mut fields = vec![
            utf8("split"),
            utf8("task_id"),
            int32("repeat_idx"),
            int32("t"),
            int32("high_idx"),
            utf8("instruction"),
            Field::new("next_instruction", DataType::Utf8, true),
            Field::new("goal_sin", DataType::Float64, false),
            Field::new("goal_cos", DataType::Float64, false),
            Field::new("goal_dist", DataType::Float64, true),
        ];
        fields.extend(token_tensor_fields());
        with_version(fields)
    })
}

/// `subgoals`: one row per (episode, annotation, subgoal).
pub fn subgoals() -> SchemaRef {
    once!(SchemaRef, { with_version(SubgoalRow::fields()) })
}

/// `episodes`: one row per episode read, whatever became of it. Fields that
/// a rejected episode cannot tell are null.
pub fn episodes() -> SchemaRef {
    once!(SchemaRef, { with_version(EpisodeRow::fields()) })
}

/// The struct of one detection in `panoramas.detections`.
pub fn detection_fields() -> arrow::datatypes::Fields {
    once!(arrow::datatypes::Fields, {
        let i16f = |n: &str| Field::new(n, DataType::Int16, false);
        arrow::datatypes::Fields::from(vec![
            utf8("object_id"),
            utf8("class"),
            i16f("x1"),
            i16f("y1"),
            i16f("x2"),
            i16f("y2"),
            int32("pixels"),
            Field::new("score", DataType::Float32, false),
        ])
    })
}

/// The list item field of `panoramas.detections`.
pub fn detection_item() -> Arc<Field> {
    once!(Arc<Field>, {
        Arc::new(Field::new(
            "item",
            DataType::Struct(detection_fields()),
            false,
        ))
    })
}

/// `panoramas`: one row per (step, view) with the view's detections.
pub fn panoramas() -> SchemaRef {
    once!(SchemaRef, {
        with_version(vec![
            utf8("split"),
            utf8("task_id"),
            int32("t"),
            Field::new("view", DataType::Int8, false),
            int32("view_rotation"),
            int32("horizon"),
            Field::new("detections", DataType::List(detection_item()), false),
        ])
    })
}

/// `per_unit`: one row per evaluated rollout unit with its scores.
pub fn per_unit() -> SchemaRef {
    once!(SchemaRef, { with_version(UnitScore::fields()) })
}

/// Every table, by the name of its folder under `OUT` (and its file in `schemas/`).
pub fn all_tables() -> Vec<(&'static str, SchemaRef)> {
    vec![
        ("steps", steps()),
        ("steps_with_tokens", steps_with_tokens()),
        ("examples", examples()),
        ("subgoals", subgoals()),
        ("episodes", episodes()),
        ("panoramas", panoramas()),
        ("per_unit", per_unit()),
    ]
}

fn type_json(dt: &DataType) -> Value {
    match dt {
        DataType::Utf8 => json!("utf8"),
        DataType::Boolean => json!("bool"),
        DataType::Int8 => json!("int8"),
        DataType::Int16 => json!("int16"),
        DataType::Int32 => json!("int32"),
        DataType::Int64 => json!("int64"),
        DataType::Float32 => json!("float32"),
        DataType::Float64 => json!("float64"),
        DataType::List(f) => json!({"list": field_json(f)}),
        DataType::FixedSizeList(f, n) => json!({"fixed_size_list": field_json(f), "size": n}),
        DataType::Struct(fields) => {
            json!({"struct": fields.iter().map(|f| field_json(f)).collect::<Vec<_>>()})
        }
        other => json!(other.to_string()),
    }
}

fn field_json(f: &Field) -> Value {
    json!({"name": f.name(), "type": type_json(f.data_type()), "nullable": f.is_nullable()})
}

/// The JSON text of a table's schema, as checked in under `schemas/`.
pub fn schema_json(table: &str, schema: &Schema) -> String {
    let mut meta: Vec<_> = schema.metadata().iter().collect();
    meta.sort();
    let v = json!({
        "table": table,
        "metadata": meta.into_iter().map(|(k, v)| (k.clone(), json!(v))).collect::<serde_json::Map<_, _>>(),
        "fields": schema.fields().iter().map(|f| field_json(f)).collect::<Vec<_>>(),
    });
    let mut s = serde_json::to_string_pretty(&v).expect("JSON serialises");
    s.push('\n');
    s
}

/// The checked-in schema file of every table: (file name, content). (The
/// rollout JSON Schema, the other file under `schemas/`, is eval's.)
pub fn schema_files() -> Vec<(String, String)> {
    all_tables()
        .into_iter()
        .map(|(name, s)| (format!("{name}.schema.json"), schema_json(name, &s)))
        .collect()
}
