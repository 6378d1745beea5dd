//! ALFRED task-type names and the short names the CLI accepts.

/// The seven ALFRED task types, in ALFRED's own spelling.
pub const TASK_TYPES: [&str; 7] = [
    "pick_and_place_simple",
    "pick_two_obj_and_place",
    "look_at_obj_in_light",
    "pick_clean_then_place_in_recep",
    "pick_heat_then_place_in_recep",
    "pick_cool_then_place_in_recep",
    "pick_and_place_with_movable_recep",
];

/// Short names (the paper calls movable-receptacle tasks "stack and place").
const SHORT_NAMES: [(&str, &str); 7] = [
    ("pick_and_place", "pick_and_place_simple"),
    ("pick_two", "pick_two_obj_and_place"),
    ("look_at", "look_at_obj_in_light"),
    ("clean", "pick_clean_then_place_in_recep"),
    ("heat", "pick_heat_then_place_in_recep"),
    ("cool", "pick_cool_then_place_in_recep"),
    ("stack_and_place", "pick_and_place_with_movable_recep"),
];

/// Which episodes a stage keeps, by task type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TaskFilter {
    /// Every task type.
    All,
    /// One ALFRED task type (its raw name).
    Only(String),
}

/// A `--task` that names no task type.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown task '{0}': use all, one of {shorts} or a raw ALFRED task type ({raw})", shorts = SHORT_NAMES.map(|(s, _)| s).join(", "), raw = TASK_TYPES.join(", "))]
pub struct UnknownTask(pub String);

impl TaskFilter {
    /// Parses `all`, a short name or a raw ALFRED task type.
    pub fn parse(name: &str) -> Result<Self, UnknownTask> {
        if name == "all" {
            return Ok(TaskFilter::All);
        }
        if let Some((_, raw)) = SHORT_NAMES.iter().find(|(short, _)| *short == name) {
            return Ok(TaskFilter::Only((*raw).to_string()));
        }
        if TASK_TYPES.contains(&name) {
            return Ok(TaskFilter::Only(name.to_string()));
        }
        Err(UnknownTask(name.to_string()))
    }

    /// True when an episode of this task type is kept.
    pub fn keeps(&self, task_type: &str) -> bool {
        match self {
            TaskFilter::All => true,
            TaskFilter::Only(t) => t == task_type,
        }
    }

    /// The name recorded in the manifest.
    pub fn name(&self) -> &str {
        match self {
            TaskFilter::All => "all",
            TaskFilter::Only(t) => t,
        }
    }
}

impl std::fmt::Display for TaskFilter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_and_raw_names() {
        assert_eq!(
            TaskFilter::parse("stack_and_place").unwrap(),
            TaskFilter::Only("pick_and_place_with_movable_recep".into())
        );
        assert_eq!(
            TaskFilter::parse("pick_two_obj_and_place").unwrap(),
            TaskFilter::Only("pick_two_obj_and_place".into())
        );
        assert_eq!(TaskFilter::parse("all").unwrap(), TaskFilter::All);
        assert!(TaskFilter::parse("stack").is_err());
        assert!(TaskFilter::parse("heat")
            .unwrap()
            .keeps("pick_heat_then_place_in_recep"));
        assert!(!TaskFilter::parse("heat")
            .unwrap()
            .keeps("pick_cool_then_place_in_recep"));
    }
}
