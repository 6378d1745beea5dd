//! `alfred-prep schema`.

use std::path::PathBuf;

use clap::Args;

/// Write the Arrow schema of every output table as JSON (the files checked
/// in under schemas/), or check that a folder matches the code.
#[derive(Debug, Args)]
pub struct SchemaArgs {
    /// Folder to write the schema files into.
    #[arg(long, default_value = "schemas")]
    out: PathBuf,
    /// Do not write: exit 1 when a file differs from the code.
    #[arg(long)]
    check: bool,
}

/// Runs `schema` and returns the exit code.
pub fn run(args: SchemaArgs) -> anyhow::Result<u8> {
    let mut stale = Vec::new();
    let mut rollout = serde_json::to_string_pretty(&alfred_prep::eval::rollout::json_schema())?;
    rollout.push('\n');
    let mut agent = serde_json::to_string_pretty(&alfred_prep::stages::navigate::agent_schema())?;
    agent.push('\n');
    let files = alfred_prep::schema::schema_files().into_iter().chain([
        ("rollout.schema.json".to_string(), rollout),
        ("agent.schema.json".to_string(), agent),
    ]);
    for (name, text) in files {
        let path = args.out.join(&name);
        if args.check {
            if std::fs::read_to_string(&path).ok().as_deref() != Some(text.as_str()) {
                stale.push(path.display().to_string());
            }
        } else {
            alfred_prep::io::write_atomic(&path, text.as_bytes())?;
            eprintln!("wrote {}", path.display());
        }
    }
    if !stale.is_empty() {
        anyhow::bail!(
            "schema files differ from the code: {} (run `alfred-prep schema --out {}`)",
            stale.join(", "),
            args.out.display()
        );
    }
    Ok(0)
}
