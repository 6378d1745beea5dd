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

fn utf8(name: &str) -> Field {
    Field::new(name, DataType::Utf8, false)
}

fn int32(name: &str) -> Field {
    Field::new(name, DataType::Int32, false)
}

/// `steps`: one row per expert low action.
pub fn steps() -> SchemaRef {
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
        // The object the agent holds before this step (SPEC 4), or null.
        Field::new("held_object", DataType::Utf8, true),
    ])
}

/// The struct of one spatial token in `steps.tokens`.
pub fn token_fields() -> arrow::datatypes::Fields {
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
}

/// The list item field of `steps.tokens`.
pub fn token_item() -> Arc<Field> {
    Arc::new(Field::new("item", DataType::Struct(token_fields()), false))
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
    let base = steps();
    let mut fields: Vec<Field> = base.fields().iter().map(|f| f.as_ref().clone()).collect();
    fields.push(Field::new("tokens", DataType::List(token_item()), false));
    fields.extend(token_tensor_fields());
    with_version(fields)
}

/// `examples` (`labels --panoramas`): one row per (navigation step,
/// annotation with subgoal rows) — everything a trainer reads, in one table.
pub fn examples() -> SchemaRef {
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
}

/// `subgoals`: one row per (episode, annotation, subgoal).
pub fn subgoals() -> SchemaRef {
    with_version(vec![
        utf8("split"),
        utf8("task_id"),
        int32("repeat_idx"),
        int32("high_idx"),
        utf8("subgoal_type"),
        utf8("instruction"),
        Field::new("next_instruction", DataType::Utf8, true),
        utf8("task_desc"),
        int32("start_t"),
        int32("end_t"),
    ])
}

/// `episodes`: one row per episode read, whatever became of it. Fields that
/// a rejected episode cannot tell are null.
pub fn episodes() -> SchemaRef {
    with_version(vec![
        utf8("split"),
        utf8("task_id"),
        Field::new("task_type", DataType::Utf8, true),
        Field::new("floor_plan", DataType::Utf8, true),
        Field::new("n_low", DataType::Int32, true),
        Field::new("n_subgoals", DataType::Int32, true),
        Field::new("n_annotations", DataType::Int32, true),
        Field::new("has_end", DataType::Boolean, true),
        Field::new("location_mismatches", DataType::Int32, true),
        utf8("status"),
    ])
}

/// The struct of one detection in `panoramas.detections`.
pub fn detection_fields() -> arrow::datatypes::Fields {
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
}

/// The list item field of `panoramas.detections`.
pub fn detection_item() -> Arc<Field> {
    Arc::new(Field::new(
        "item",
        DataType::Struct(detection_fields()),
        false,
    ))
}

/// `panoramas`: one row per (step, view) with the view's detections.
pub fn panoramas() -> SchemaRef {
    with_version(vec![
        utf8("split"),
        utf8("task_id"),
        int32("t"),
        Field::new("view", DataType::Int8, false),
        int32("view_rotation"),
        int32("horizon"),
        Field::new("detections", DataType::List(detection_item()), false),
    ])
}

/// `per_unit`: one row per evaluated rollout unit with its scores.
pub fn per_unit() -> SchemaRef {
    let nullable = |n: &str, t: DataType| Field::new(n, t, true);
    with_version(vec![
        utf8("name"),
        utf8("split"),
        utf8("task_id"),
        int32("repeat_idx"),
        utf8("mode"),
        nullable("subgoal_idx", DataType::Int32),
        nullable("subgoal_type", DataType::Utf8),
        nullable("success", DataType::Boolean),
        nullable("pl", DataType::Int32),
        nullable("expert_pl", DataType::Int32),
        nullable("spl", DataType::Float64),
        nullable("f1", DataType::Float64),
        nullable("exact", DataType::Boolean),
        nullable("gc_met", DataType::Int32),
        nullable("gc_total", DataType::Int32),
        utf8("status"),
    ])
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
