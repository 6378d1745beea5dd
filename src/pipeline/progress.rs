//! Progress bars on stderr (hidden when stderr is not a terminal or when
//! the caller asks for quiet).

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// A progress bar over `n` items labelled `what`.
pub fn bar(n: u64, what: &str, show: bool) -> ProgressBar {
    let pb = ProgressBar::with_draw_target(
        Some(n),
        if show {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        },
    );
    pb.set_style(
        ProgressStyle::with_template("{prefix:>10} [{bar:40}] {pos}/{len} {per_sec} eta {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    pb.set_prefix(what.to_string());
    pb
}
