//! The Slurm job scripts for real (pipelines/slurm/): a private one-node
//! cluster — its own munge key and socket, slurmctld and slurmd on free
//! loopback ports, `proctrack/linuxproc`, `task/none`, every file in a
//! temporary folder — runs the fixture pipeline as a 4-task job array and
//! the dependent merge job through `submit.sh`, and the result equals a
//! single run: the same bytes for every file but the shard-named table
//! files, and the same rows for each table. Every daemon started is stopped
//! by its PID.
//!
//! Needs Debian's slurmctld, slurmd, slurm-client and munge and root (slurmd
//! starts jobs as their user). `.ci/run` installs them and sets
//! `ALFRED_PREP_SLURM=1`, which makes the test run (and fail where the
//! packages or root are missing); without it (read when the tests are
//! built) the test is reported as ignored, not as passed.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use common::*;

/// Stops the daemons it holds the PID files of, in reverse order.
struct Daemons(Vec<(String, PathBuf)>);

impl Drop for Daemons {
    fn drop(&mut self) {
        for (name, pid_file) in self.0.iter().rev() {
            let Some(pid) = std::fs::read_to_string(pid_file)
                .ok()
                .and_then(|s| s.trim().parse::<i32>().ok())
            else {
                eprintln!("slurm test: no PID file for {name}");
                continue;
            };
            let _ = Command::new("kill").arg(pid.to_string()).status();
            let start = Instant::now();
            while Path::new(&format!("/proc/{pid}")).exists()
                && start.elapsed() < Duration::from_secs(10)
            {
                std::thread::sleep(Duration::from_millis(100));
            }
            if Path::new(&format!("/proc/{pid}")).exists() {
                let _ = Command::new("kill").args(["-9", &pid.to_string()]).status();
            }
        }
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn wait_for(what: &str, secs: u64, mut ok: impl FnMut() -> bool) {
    let start = Instant::now();
    while !ok() {
        assert!(
            start.elapsed() < Duration::from_secs(secs),
            "timed out waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(250));
    }
}

fn output(cmd: &mut Command) -> String {
    let o = cmd.output().unwrap_or_else(|e| panic!("{cmd:?}: {e}"));
    String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr)
}

/// Every file under `dir` but manifest.json and .state/, with its bytes.
fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            let rel = p.strip_prefix(dir).unwrap().display().to_string();
            if rel == ".state" || rel == "manifest.json" {
                continue;
            }
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[test]
#[cfg_attr(
    not(alfred_prep_slurm),
    ignore = "set ALFRED_PREP_SLURM=1 (needs root, Debian's slurmctld, slurmd, slurm-client, munge)"
)]
fn a_slurm_job_array_and_merge_equal_a_single_run() {
    let have = ["munged", "slurmctld", "slurmd", "sbatch"].iter().all(|c| {
        Command::new("sh")
            .args(["-c", &format!("command -v {c}")])
            .output()
            .is_ok_and(|o| o.status.success())
    });
    let root_user = output(Command::new("id").arg("-u")).trim() == "0";
    assert!(
        have && root_user,
        "ALFRED_PREP_SLURM is set but munge/slurm are missing or this is not root"
    );
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let p = |n: &str| t.join(n).display().to_string();
    for d in ["munge", "spool", "state", "logs", "work"] {
        std::fs::create_dir_all(t.join(d)).unwrap();
    }
    use std::os::unix::fs::PermissionsExt;
    for d in ["", "munge"] {
        std::fs::set_permissions(t.join(d), std::fs::Permissions::from_mode(0o700)).unwrap();
    }
    let key: Vec<u8> = (0..1024u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    std::fs::write(t.join("munge/key"), key).unwrap();
    std::fs::set_permissions(t.join("munge/key"), std::fs::Permissions::from_mode(0o400)).unwrap();
    let mut daemons = Daemons(Vec::new());
    let socket = p("munge/socket");
    let o = output(Command::new("munged").args([
        "--force",
        &format!("--key-file={}", p("munge/key")),
        &format!("--socket={socket}"),
        &format!("--pid-file={}", p("munge/pid")),
        &format!("--log-file={}", p("munge/log")),
        &format!("--seed-file={}", p("munge/seed")),
    ]));
    wait_for("munged", 20, || t.join("munge/pid").exists());
    daemons.0.push(("munged".into(), t.join("munge/pid")));
    let _ = o;

    let host = output(&mut Command::new("hostname")).trim().to_string();
    let node = output(Command::new("slurmd").arg("-C"));
    let cpus = node
        .split_whitespace()
        .find_map(|w| w.strip_prefix("CPUs="))
        .unwrap_or("1")
        .to_string();
    let user = output(Command::new("id").arg("-un")).trim().to_string();
    let conf = format!(
        "ClusterName=alfredprep\nSlurmctldHost={host}(127.0.0.1)\nSlurmctldPort={}\nSlurmdPort={}\n\
         AuthType=auth/munge\nAuthInfo=socket={socket}\nCredType=cred/munge\n\
         SlurmUser={user}\nSlurmdUser=root\nStateSaveLocation={}\nSlurmdSpoolDir={}\n\
         SlurmctldPidFile={}\nSlurmdPidFile={}\nSlurmctldLogFile={}\nSlurmdLogFile={}\n\
         ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\nMpiDefault=none\n\
         SchedulerType=sched/backfill\nSelectType=select/cons_tres\nSelectTypeParameters=CR_Core\n\
         ReturnToService=2\nJobAcctGatherType=jobacct_gather/none\nAccountingStorageType=accounting_storage/none\n\
         MinJobAge=600\nSlurmctldTimeout=30\nSlurmdTimeout=30\nInactiveLimit=0\n\
         NodeName={host} NodeAddr=127.0.0.1 CPUs={cpus} RealMemory=2000 State=UNKNOWN\n\
         PartitionName=main Nodes={host} Default=YES MaxTime=INFINITE State=UP\n",
        free_port(),
        free_port(),
        p("state"),
        p("spool"),
        p("state/slurmctld.pid"),
        p("spool/slurmd.pid"),
        p("logs/slurmctld.log"),
        p("logs/slurmd.log"),
    );
    let conf_path = t.join("slurm.conf");
    std::fs::write(&conf_path, conf).unwrap();
    let env = |c: &mut Command| {
        c.env("SLURM_CONF", &conf_path);
    };
    let mut ctld = Command::new("slurmctld");
    env(&mut ctld);
    let o = output(ctld.args(["-f", conf_path.to_str().unwrap()]));
    wait_for("slurmctld", 30, || t.join("state/slurmctld.pid").exists());
    daemons
        .0
        .push(("slurmctld".into(), t.join("state/slurmctld.pid")));
    let mut d = Command::new("slurmd");
    env(&mut d);
    let o2 = output(d.args(["-f", conf_path.to_str().unwrap()]));
    wait_for("slurmd", 30, || t.join("spool/slurmd.pid").exists());
    daemons
        .0
        .push(("slurmd".into(), t.join("spool/slurmd.pid")));
    let logs = || {
        format!(
            "{o}\n{o2}\n--- slurmctld.log\n{}\n--- slurmd.log\n{}",
            std::fs::read_to_string(t.join("logs/slurmctld.log")).unwrap_or_default(),
            std::fs::read_to_string(t.join("logs/slurmd.log")).unwrap_or_default()
        )
    };
    let sinfo = || {
        let mut c = Command::new("sinfo");
        env(&mut c);
        output(c.args(["-h", "-o", "%T"])).trim().to_string()
    };
    let start = Instant::now();
    while sinfo() != "idle" {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the node never became idle: {}\n{}",
            sinfo(),
            logs()
        );
        std::thread::sleep(Duration::from_millis(500));
    }

    // A single run, then the same pipeline as 4 array tasks and a merge.
    let fixture = root().join("pipelines/fixture.toml");
    let single = t.join("single");
    let (code, _, err) = run(&[
        "run",
        "-q",
        fixture.to_str().unwrap(),
        "--set",
        &format!("out={}", single.display()),
    ]);
    assert_eq!(code, 0, "{err}");
    let cluster = t.join("cluster");
    let mut submit = Command::new(root().join("pipelines/slurm/submit.sh"));
    env(&mut submit);
    let o = submit
        .current_dir(t.join("work"))
        .env("ALFRED_PREP", env!("CARGO_BIN_EXE_alfred-prep"))
        .args([
            fixture.to_str().unwrap(),
            "4",
            "--cpus",
            "1",
            "--mem",
            "400M",
            "--time",
            "00:10:00",
        ])
        .args(["--set", &format!("out={}", cluster.display())])
        .output()
        .unwrap();
    let ids = String::from_utf8_lossy(&o.stdout).trim().to_string();
    assert!(
        o.status.success(),
        "submit.sh: {ids}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let (array, merge) = ids.split_once(' ').unwrap();
    let state = |job: &str| {
        let mut c = Command::new("scontrol");
        env(&mut c);
        let text = output(c.args(["show", "job", job]));
        let mut states: Vec<String> = text
            .split_whitespace()
            .filter_map(|w| w.strip_prefix("JobState="))
            .map(String::from)
            .collect();
        states.sort();
        states.dedup();
        states
    };
    let start = Instant::now();
    loop {
        let m = state(merge);
        if m == ["COMPLETED"] {
            break;
        }
        let a = state(array);
        let failed = |s: &[String]| {
            s.iter().any(|x| {
                matches!(
                    x.as_str(),
                    "FAILED" | "CANCELLED" | "TIMEOUT" | "NODE_FAIL" | "OUT_OF_MEMORY"
                )
            })
        };
        assert!(
            !failed(&m) && !failed(&a) && start.elapsed() < Duration::from_secs(300),
            "array {a:?}, merge {m:?}\n{}\njob logs:\n{}",
            logs(),
            std::fs::read_dir(t.join("work"))
                .unwrap()
                .map(|e| std::fs::read_to_string(e.unwrap().path()).unwrap_or_default())
                .collect::<Vec<_>>()
                .join("\n")
        );
        std::thread::sleep(Duration::from_millis(500));
    }
    assert_eq!(state(array), ["COMPLETED"]);

    // The same bytes but for the shard-named files (table parts, and the
    // shards' rollouts the merge concatenated); the tables hold the same rows.
    let (a, b) = (files(&single), files(&cluster));
    let tables = [
        "panoramas/",
        "steps/",
        "subgoals/",
        "episodes/",
        "examples/",
    ];
    let plain = |m: &BTreeMap<String, Vec<u8>>| -> BTreeMap<String, Vec<u8>> {
        m.iter()
            .filter(|(k, _)| !tables.iter().any(|t| k.starts_with(t)) && !k.contains(".shard-"))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect()
    };
    let (pa, pb) = (plain(&a), plain(&b));
    assert_eq!(pa.keys().collect::<Vec<_>>(), pb.keys().collect::<Vec<_>>());
    for (k, v) in &pa {
        if k == "README.md" {
            // The card names the files: shard files in the cluster run.
            assert_eq!(
                common::card_without_file_names(v),
                common::card_without_file_names(&pb[k]),
                "the dataset card differs between the single run and the cluster run"
            );
            continue;
        }
        assert!(
            v == &pb[k],
            "{k} differs between the single run and the cluster run"
        );
    }
    assert!(pa.contains_key("metrics.json") && pa.contains_key("README.md"));
    for table in tables {
        let t = table.trim_end_matches('/');
        let x = concat(&read_table(&single.join(t)));
        let y = concat(&read_table(&cluster.join(t)));
        assert_eq!(x, y, "{t}");
        assert_eq!(
            common::shards(&cluster.join(t)).len(),
            4,
            "{t}: one file per shard"
        );
    }
    drop(daemons);
}
