//! Pipeline files (`pipelines/*.toml`): variables with defaults and the
//! stages that use them, resolved into command lines of the stage commands.
//!
//! ```toml
//! [vars]
//! data = "../fixtures/alfred"      # relative to this file's folder
//! layouts = "../fixtures/layouts"
//! out = "../out/fixture"
//!
//! [[stage]]
//! run = "panoramas"                # the command; its flags follow
//! data = "${data}"
//! out = "${out}"
//! frames = "mcap"
//! ```
//!
//! Every key of a stage but `run` and `id` (the stage's name, by default
//! the command's) is a flag of the command
//! (`task_id` is `--task-id`); a list repeats the flag, `true` sets a
//! switch. Relative paths written in the file resolve against the file's
//! folder; a value given with `--set` resolves against the working
//! directory.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::pipeline::stage::Stage;

/// The stage commands a pipeline can name: the binary's registry, which
/// owns the flags (the library never parses a command line).
pub trait Commands {
    /// Every stage command, for messages.
    fn names(&self) -> Vec<&'static str>;
    /// Whether `flag` of `command` takes a path (resolved against the
    /// pipeline file's folder when relative).
    fn is_path(&self, command: &str, flag: &str) -> bool;
    /// A stage from its flags (`argv` without the program name).
    fn parse(&self, command: &str, argv: &[String]) -> anyhow::Result<Box<dyn Stage>>;
}

/// A flag value after substitution.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// A string (paths already resolved).
    Str(String),
    /// A switch that is set.
    Switch,
    /// A repeated flag.
    List(Vec<String>),
}

/// One stage of a pipeline, resolved.
pub struct StageSpec {
    /// Unique name (defaults to the command).
    pub name: String,
    /// Flags in file order, values resolved.
    pub args: Vec<(String, Value)>,
    /// The stage they configure.
    pub stage: Box<dyn Stage>,
}

impl StageSpec {
    /// The value of a string flag.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.args.iter().find_map(|(k, v)| match v {
            Value::Str(s) if k == key => Some(s.as_str()),
            _ => None,
        })
    }

    /// The command line (without the program name).
    pub fn argv(&self) -> Vec<String> {
        argv(&self.args)
    }
}

fn argv(args: &[(String, Value)]) -> Vec<String> {
    let mut v = Vec::new();
    for (k, val) in args {
        let flag = format!("--{}", k.replace('_', "-"));
        match val {
            Value::Str(s) => {
                v.push(flag);
                v.push(s.clone());
            }
            Value::Switch => v.push(flag),
            Value::List(items) => {
                for s in items {
                    v.push(flag.clone());
                    v.push(s.clone());
                }
            }
        }
    }
    v
}

/// A pipeline file that cannot be run, and why.
#[derive(Debug, thiserror::Error)]
#[error("{}: {message}", file.display())]
pub struct PlanError {
    /// The pipeline file.
    pub file: PathBuf,
    /// What is wrong, with the stage or variable it concerns.
    pub message: String,
}

/// A pipeline file, resolved.
pub struct Pipeline {
    /// The file.
    pub file: PathBuf,
    /// The variables, resolved (paths as written after substitution).
    pub vars: BTreeMap<String, String>,
    /// `${out}` as an absolute path: where `.state/` lives.
    pub out: PathBuf,
    /// The stages in order.
    pub stages: Vec<StageSpec>,
}

/// A variable: its value and the folder its relative paths resolve against.
#[derive(Debug, Clone)]
struct Var {
    value: String,
    base: PathBuf,
}

pub use crate::io::outdir::normalize;

/// The longest value a substitution may make (a path or a flag value; 64
/// KiB is far beyond any, and variables that double each other stop here
/// instead of exhausting memory).
const MAX_VALUE: usize = 64 << 10;

/// The words of the error for a value over [`MAX_VALUE`].
const TOO_LONG: &str = "of more than";

/// Substitutes `${name}` in `s`; returns the text and the variable it starts
/// with, if any.
fn substitute<'a>(
    s: &str,
    lookup: &dyn Fn(&str) -> Option<&'a Var>,
) -> Result<(String, Option<&'a Var>), String> {
    let mut out = String::new();
    let mut rest = s;
    let mut leading = None;
    let mut first = true;
    while let Some(at) = rest.find("${") {
        out.push_str(&rest[..at]);
        let end = rest[at..]
            .find('}')
            .ok_or_else(|| format!("'{s}': unclosed ${{"))?;
        let name = &rest[at + 2..at + end];
        let var = lookup(name).ok_or_else(|| format!("'{s}': unknown variable '{name}'"))?;
        if first && at == 0 {
            leading = Some(var);
        }
        first = false;
        if out.len() + var.value.len() > MAX_VALUE {
            return Err(format!(
                "'{}': substituting ${{{name}}} makes a value {TOO_LONG} {MAX_VALUE} bytes \
                 (do variables double each other?)",
                s.chars().take(60).collect::<String>()
            ));
        }
        out.push_str(&var.value);
        rest = &rest[at + end + 1..];
    }
    out.push_str(rest);
    Ok((out, leading))
}

fn scalar(v: &toml::Value) -> Option<String> {
    match v {
        toml::Value::String(s) => Some(s.clone()),
        toml::Value::Integer(i) => Some(i.to_string()),
        toml::Value::Float(f) => Some(f.to_string()),
        _ => None,
    }
}

impl Pipeline {
    /// Reads and resolves a pipeline file with `--set` overrides.
    pub fn load(
        file: &Path,
        sets: &[(String, String)],
        commands: &dyn Commands,
    ) -> Result<Pipeline, PlanError> {
        let cwd = std::env::current_dir().map_err(|e| PlanError {
            file: file.to_path_buf(),
            message: format!("working directory: {e}"),
        })?;
        let file_abs = normalize(&cwd, file);
        let here = file_abs
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| cwd.clone());
        let err = |message: String| PlanError {
            file: file.to_path_buf(),
            message,
        };
        let text = std::fs::read_to_string(file).map_err(|e| err(e.to_string()))?;
        let table: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| err(e.to_string()))?;
        for key in table.keys() {
            if key != "vars" && key != "stage" {
                return Err(err(format!(
                    "unknown top-level key '{key}' (expected [vars] and [[stage]])"
                )));
            }
        }

        // Variables: file defaults, then --set.
        let mut raw: BTreeMap<String, Var> = BTreeMap::new();
        if let Some(v) = table.get("vars") {
            let t = v
                .as_table()
                .ok_or_else(|| err("[vars] must be a table".into()))?;
            for (k, v) in t {
                let value = scalar(v)
                    .ok_or_else(|| err(format!("variable '{k}' must be a string or a number")))?;
                raw.insert(
                    k.clone(),
                    Var {
                        value,
                        base: here.clone(),
                    },
                );
            }
        }
        for (k, v) in sets {
            if !raw.contains_key(k) {
                return Err(err(format!(
                    "--set {k}: no such variable (the file declares: {})",
                    raw.keys().cloned().collect::<Vec<_>>().join(", ")
                )));
            }
            raw.insert(
                k.clone(),
                Var {
                    value: v.clone(),
                    base: cwd.clone(),
                },
            );
        }
        for needed in ["data", "layouts", "out"] {
            match raw.get(needed) {
                None => return Err(err(format!("[vars] must declare '{needed}'"))),
                Some(v) if v.value.is_empty() => {
                    return Err(err(format!(
                        "variable '{needed}' has no value: pass --set {needed}=..."
                    )))
                }
                _ => {}
            }
        }
        // Variables may use earlier-resolved variables; resolve to a fixed point.
        let mut vars: BTreeMap<String, Var> = BTreeMap::new();
        for _ in 0..=raw.len() {
            let mut progressed = false;
            for (k, v) in &raw {
                if vars.contains_key(k) {
                    continue;
                }
                let ready = |name: &str| vars.get(name);
                match substitute(&v.value, &ready) {
                    Ok((value, leading)) => {
                        let base = leading.map_or(v.base.clone(), |l| l.base.clone());
                        vars.insert(k.clone(), Var { value, base });
                        progressed = true;
                    }
                    // Too long is final; an unknown name may be one not
                    // resolved yet.
                    Err(e) if e.contains(TOO_LONG) => {
                        return Err(err(format!("variable '{k}': {e}")));
                    }
                    Err(_) => {}
                }
            }
            if !progressed {
                break;
            }
        }
        if let Some((k, v)) = raw.iter().find(|(k, _)| !vars.contains_key(*k)) {
            let all = |name: &str| raw.get(name);
            let problem = substitute(&v.value, &all)
                .err()
                .unwrap_or_else(|| "variables refer to each other in a cycle".to_string());
            return Err(err(format!("variable '{k}': {problem}")));
        }

        // Stages.
        let list = match table.get("stage") {
            Some(toml::Value::Array(a)) => a,
            Some(_) => return Err(err("'stage' must be an array of tables ([[stage]])".into())),
            None => return Err(err("no [[stage]] declared".into())),
        };
        let lookup = |name: &str| vars.get(name);
        let mut stages: Vec<StageSpec> = Vec::new();
        for (i, st) in list.iter().enumerate() {
            let t = st
                .as_table()
                .ok_or_else(|| err(format!("stage {}: not a table", i + 1)))?;
            let names = commands.names().join(", ");
            let run = t.get("run").and_then(|v| v.as_str()).ok_or_else(|| {
                err(format!(
                    "stage {}: missing run = \"...\" (one of {names})",
                    i + 1,
                ))
            })?;
            if !commands.names().contains(&run) {
                return Err(err(format!(
                    "stage {}: unknown command '{run}' (one of {names})",
                    i + 1,
                )));
            }
            let name = match t.get("id") {
                Some(v) => v
                    .as_str()
                    .ok_or_else(|| err(format!("stage {}: id must be a string", i + 1)))?
                    .to_string(),
                None => run.to_string(),
            };
            if !name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
                || name.is_empty()
            {
                return Err(err(format!(
                    "stage id '{name}': only letters, digits, '-' and '_'"
                )));
            }
            if stages.iter().any(|s| s.name == name) {
                return Err(err(format!(
                    "two stages have the id '{name}': give one an id = \"...\""
                )));
            }
            let ctx = |m: String| err(format!("stage '{name}': {m}"));
            let mut args = Vec::new();
            for (k, v) in t {
                if k == "run" || k == "id" {
                    continue;
                }
                if k == "shard" || k == "jobs" || k == "quiet" {
                    return Err(ctx(format!(
                        "'{k}' is given to `alfred-prep run` (--{k}), not in the file"
                    )));
                }
                let is_path = commands.is_path(run, k);
                let resolve = |s: &str| -> Result<String, PlanError> {
                    let (value, leading) = substitute(s, &lookup).map_err(&ctx)?;
                    if !is_path || value.is_empty() {
                        return Ok(value);
                    }
                    let base = leading.map_or(here.as_path(), |v| v.base.as_path());
                    Ok(normalize(base, Path::new(&value)).display().to_string())
                };
                let value = match v {
                    toml::Value::Boolean(true) => Value::Switch,
                    toml::Value::Boolean(false) => continue,
                    toml::Value::Array(items) => Value::List(
                        items
                            .iter()
                            .map(|x| {
                                scalar(x)
                                    .ok_or_else(|| {
                                        ctx(format!("'{k}': list items must be strings"))
                                    })
                                    .and_then(|s| resolve(&s))
                            })
                            .collect::<Result<_, _>>()?,
                    ),
                    other => Value::Str(resolve(&scalar(other).ok_or_else(|| {
                        ctx(format!("'{k}' must be a string, number, boolean or list"))
                    })?)?),
                };
                args.push((k.clone(), value));
            }
            let stage = commands
                .parse(run, &argv(&args))
                .map_err(|e| ctx(format!("{e:#}\n(nothing was run)")))?;
            stages.push(StageSpec { name, args, stage });
        }
        let out_var = &vars["out"];
        let out = normalize(&out_var.base, Path::new(&out_var.value));
        Ok(Pipeline {
            file: file_abs,
            vars: vars.into_iter().map(|(k, v)| (k, v.value)).collect(),
            out,
            stages,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A registry of one command, `labels`, whose path flags are `data`,
    /// `out` and `panoramas`.
    struct Fake;

    impl Commands for Fake {
        fn names(&self) -> Vec<&'static str> {
            vec!["labels"]
        }
        fn is_path(&self, _: &str, flag: &str) -> bool {
            matches!(flag, "data" | "out" | "panoramas")
        }
        fn parse(&self, _: &str, argv: &[String]) -> anyhow::Result<Box<dyn Stage>> {
            let get = |f: &str| {
                argv.iter()
                    .position(|a| a == f)
                    .map(|i| PathBuf::from(&argv[i + 1]))
            };
            Ok(Box::new(FakeLabels {
                data: get("--data").unwrap_or_default(),
                out: get("--out").unwrap_or_default(),
                panoramas: get("--panoramas"),
            }))
        }
    }

    /// A stand-in stage (the runner never names a real one).
    #[derive(serde::Serialize)]
    struct FakeLabels {
        data: PathBuf,
        out: PathBuf,
        panoramas: Option<PathBuf>,
    }

    impl crate::pipeline::stage::StageConfig for FakeLabels {
        const COMMAND: &'static str = "labels";
        const SHARDABLE: bool = true;
        const OUTPUTS: &'static [(&'static str, &'static str)] = &[("steps", "")];
        fn inputs(&self) -> Vec<(&'static str, &Path)> {
            let mut v = vec![("--data", self.data.as_path())];
            v.extend(self.panoramas.as_deref().map(|p| ("--panoramas", p)));
            v
        }
        fn out(&self) -> &Path {
            &self.out
        }
        fn run(
            &self,
            _: &crate::pipeline::stage::StageCtx,
        ) -> anyhow::Result<crate::pipeline::stage::Outcome> {
            unreachable!("plan tests never run a stage")
        }
    }

    fn load(p: &Path, sets: &[(String, String)]) -> Result<Pipeline, String> {
        Pipeline::load(p, sets, &Fake).map_err(|e| e.to_string())
    }

    fn write(dir: &Path, text: &str) -> PathBuf {
        let p = dir.join("p.toml");
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn resolves_variables_and_paths() {
        let d = tempfile::tempdir().unwrap();
        let p = write(
            d.path(),
            r#"
[vars]
data = "data"
layouts = "/abs/layouts"
out = "../out"
task = "stack_and_place"
pan = "${out}/panoramas"

[[stage]]
run = "labels"
data = "${data}"
out = "${out}"
panoramas = "${pan}"
task = "${task}"
"#,
        );
        let pl = load(&p, &[]).unwrap();
        let here = normalize(&std::env::current_dir().unwrap(), d.path());
        let s = &pl.stages[0];
        assert_eq!(s.name, "labels");
        assert_eq!(
            s.get("data").unwrap(),
            here.join("data").display().to_string()
        );
        assert_eq!(
            s.get("panoramas").unwrap(),
            here.parent()
                .unwrap()
                .join("out/panoramas")
                .display()
                .to_string()
        );
        assert_eq!(s.get("task").unwrap(), "stack_and_place");
        assert_eq!(pl.out, here.parent().unwrap().join("out"));
        assert!(s.argv().contains(&"--task".to_string()));
        assert_eq!(s.stage.out(), pl.out.as_path());

        // --set values resolve against the working directory.
        let pl = load(&p, &[("out".into(), "/elsewhere/o".into())]).unwrap();
        assert_eq!(pl.stages[0].get("out").unwrap(), "/elsewhere/o");
        assert_eq!(
            pl.stages[0].get("panoramas").unwrap(),
            "/elsewhere/o/panoramas"
        );
        let pl = load(&p, &[("out".into(), "rel".into())]).unwrap();
        let cwd = std::env::current_dir().unwrap();
        assert_eq!(pl.out, normalize(&cwd, Path::new("rel")));
    }

    #[test]
    fn clear_errors() {
        let d = tempfile::tempdir().unwrap();
        let base = "[vars]\ndata = \"d\"\nlayouts = \"l\"\nout = \"o\"\n";
        let cases = [
            (base.to_string(), "no [[stage]]"),
            (format!("{base}[[stage]]\nrun = \"paint\"\n"), "unknown command 'paint'"),
            (format!("{base}[[stage]]\nrun = \"labels\"\ndata = \"${{nope}}\"\n"), "unknown variable 'nope'"),
            (format!("{base}[[stage]]\nrun = \"labels\"\n[[stage]]\nrun = \"labels\"\n"), "two stages have the id 'labels'"),
            ("[vars]\ndata = \"\"\nlayouts = \"l\"\nout = \"o\"\n[[stage]]\nrun = \"labels\"\n".to_string(), "pass --set data="),
            ("[vars]\nlayouts = \"l\"\nout = \"o\"\n[[stage]]\nrun = \"labels\"\n".to_string(), "must declare 'data'"),
            ("[vars]\ndata = \"${out}\"\nlayouts = \"l\"\nout = \"${data}\"\n[[stage]]\nrun = \"labels\"\n".to_string(), "cycle"),
            (format!("{base}[[stage]]\nrun = \"labels\"\njobs = 3\n"), "--jobs"),
            (format!("{base}[[stage]]\nrun = \"labels\"\nquiet = true\n"), "--quiet"),
            ("[vars\n".to_string(), "p.toml"),
            (
                {
                    let mut t = String::from("[vars]\ndata = \"d\"\nlayouts = \"l\"\nout = \"${a40}\"\na0 = \"xxxxxxxxxxxxxxxx\"\n");
                    for i in 1..=40 {
                        t += &format!("a{i} = \"${{a{}}}${{a{}}}\"\n", i - 1, i - 1);
                    }
                    t + "[[stage]]\nrun = \"labels\"\n"
                },
                "more than 65536 bytes",
            ),
        ];
        for (text, want) in cases {
            let p = write(d.path(), &text);
            let e = load(&p, &[]).err().unwrap();
            assert!(e.contains(want), "{e} should say {want}");
            assert!(e.contains("p.toml"), "{e} should name the file");
        }
        let p = write(d.path(), &format!("{base}[[stage]]\nrun = \"labels\"\n"));
        let e = load(&p, &[("dta".into(), "x".into())]).err().unwrap();
        assert!(e.contains("--set dta: no such variable"), "{e}");
    }
}
