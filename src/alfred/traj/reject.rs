//! The rejection taxonomy of contract §1: why an input was rejected (invalid)
//! or skipped (expected), with a detail for a person.

/// Why an episode was rejected (invalid input) or skipped (expected).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Reason {
    /// The file could not be read.
    Unreadable,
    /// The file is not valid UTF-8.
    InvalidUtf8,
    /// The file is not valid JSON (syntax, truncation, nesting too deep).
    InvalidJson,
    /// A needed field is missing or of the wrong type.
    BadField,
    /// A `discrete_action.action` is not one of ALFRED's low-level actions.
    UnknownAction,
    /// A low action's `high_idx` names no subgoal.
    HighIdxOutOfRange,
    /// A coordinate is non-finite or beyond 100 m.
    BadCoordinate,
    /// A rotation is not 0, 90, 180 or 270.
    BadRotation,
    /// A horizon is not a multiple of 15 in [-30, 60].
    BadHorizon,
    /// The `task_id` is not `[A-Za-z0-9_-]+`.
    BadTaskId,
    /// An earlier episode (in path order) has the same `task_id`.
    DuplicateTaskId,
    /// The floor plan's layout or receptacle file is missing or broken.
    BadLayout,
    /// The file is larger than the per-episode cap (not read whole).
    TooLarge,
    /// `labels --panoramas`: the panorama folder has no views of this
    /// episode (its tokens would all be empty).
    NoPanorama,
    /// Expected skip: no expert plan (test splits).
    NoPlan,
    /// Expected skip: outside the `--task` filter.
    TaskFilter,
}

impl Reason {
    /// The name used on stderr, in the manifest and in `status` columns.
    pub fn as_str(self) -> &'static str {
        match self {
            Reason::Unreadable => "unreadable",
            Reason::InvalidUtf8 => "invalid_utf8",
            Reason::InvalidJson => "invalid_json",
            Reason::BadField => "bad_field",
            Reason::UnknownAction => "unknown_action",
            Reason::HighIdxOutOfRange => "high_idx_out_of_range",
            Reason::BadCoordinate => "bad_coordinate",
            Reason::BadRotation => "bad_rotation",
            Reason::BadHorizon => "bad_horizon",
            Reason::BadTaskId => "bad_task_id",
            Reason::DuplicateTaskId => "duplicate_task_id",
            Reason::BadLayout => "bad_layout",
            Reason::TooLarge => "too_large",
            Reason::NoPanorama => "no_panorama",
            Reason::NoPlan => "no_plan",
            Reason::TaskFilter => "task_filter",
        }
    }

    /// Expected skips do not change the exit code.
    pub fn is_expected(self) -> bool {
        matches!(self, Reason::NoPlan | Reason::TaskFilter)
    }
}

/// A rejected episode: the reason and a human-readable detail.
#[derive(Debug, Clone, PartialEq)]
pub struct Rejection {
    /// The category.
    pub reason: Reason,
    /// What exactly is wrong, for a person.
    pub detail: String,
}

impl Rejection {
    /// An expected skip (no detail).
    pub fn expected(reason: Reason) -> Rejection {
        Rejection {
            reason,
            detail: String::new(),
        }
    }
}

impl Rejection {
    /// A rejection with its reason and detail.
    pub fn new(reason: Reason, detail: impl Into<String>) -> Self {
        Rejection {
            reason,
            detail: detail.into(),
        }
    }
}
