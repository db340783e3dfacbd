//! A single-node Slurm cluster for the tests: `scripts/slurm-up.sh` in a temp dir (on free
//! ports), stopped by pid (`scripts/slurm-down.sh`) when dropped.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use anyhow::{Context as _, bail};

use crate::{CmdOutput, repo_root, run};

/// A running slurmctld + slurmd + munged, everything in one temp dir.
#[derive(Debug)]
pub struct SlurmCluster {
    dir: tempfile::TempDir,
    conf: PathBuf,
}

/// Two consecutive free loopback ports (slurmctld, slurmd).
fn free_port_pair() -> anyhow::Result<u16> {
    for _ in 0..50 {
        let a = TcpListener::bind("127.0.0.1:0")?;
        let p = a.local_addr()?.port();
        if p < u16::MAX && TcpListener::bind(("127.0.0.1", p + 1)).is_ok() {
            return Ok(p);
        }
    }
    bail!("found no two consecutive free ports for slurmctld and slurmd")
}

impl SlurmCluster {
    /// Brings the cluster up (installing Slurm with apt-get where it is missing and can be).
    /// `None`, said loudly, where Slurm cannot be had; with `CI=true` that is an error.
    pub fn start() -> anyhow::Result<Option<Self>> {
        let dir = tempfile::Builder::new()
            .prefix("hrl-e2e-slurm-")
            .tempdir()?;
        let mut cmd = Command::new(repo_root().join("scripts/slurm-up.sh"));
        cmd.arg(dir.path())
            .env("SLURM_TEST_PORTS", free_port_pair()?.to_string());
        let out = run(cmd, None, Duration::from_secs(300))?;
        if out.status.code() == Some(3) {
            anyhow::ensure!(
                std::env::var("CI").as_deref() != Ok("true"),
                "Slurm is needed (CI=true: a skip is a failure): {}",
                out.stderr.trim()
            );
            eprintln!("SKIPPED: the Slurm tests need Slurm: {}", out.stderr.trim());
            return Ok(None);
        }
        let out = out.ok().context("scripts/slurm-up.sh failed")?;
        let conf = PathBuf::from(out.stdout.trim());
        Ok(Some(Self { dir, conf }))
    }

    /// `SLURM_CONF` for commands that talk to this cluster.
    pub fn conf(&self) -> &Path {
        &self.conf
    }

    /// A directory inside the cluster's temp dir, created (the "shared file system").
    pub fn dir(&self, name: &str) -> anyhow::Result<PathBuf> {
        let d = self.dir.path().join(name);
        std::fs::create_dir_all(&d)?;
        Ok(d)
    }

    /// A Slurm command against this cluster (`squeue`, `scancel`, ...).
    pub fn command(&self, program: &str, args: &[&str]) -> anyhow::Result<CmdOutput> {
        let mut cmd = Command::new(program);
        cmd.args(args).env("SLURM_CONF", &self.conf);
        run(cmd, None, Duration::from_secs(30))
    }

    /// Every task of array job `job` as (index, state) from `squeue --json --states=all`,
    /// sorted by index.
    pub fn tasks_of(&self, job: &str) -> anyhow::Result<Vec<(u32, String)>> {
        let out = self
            .command("squeue", &["--json", "--states=all", "--jobs", job])?
            .ok()?;
        let doc = out.json()?;
        let mut tasks = Vec::new();
        let number = |v: &serde_json::Value| v.as_u64().or_else(|| v["number"].as_u64());
        // squeue's --json ignores --jobs on some versions: filter here.
        let ours = |j: &&serde_json::Value| {
            number(&j["array_job_id"]).map(|n| n.to_string()) == Some(job.to_owned())
        };
        for j in doc["jobs"].as_array().into_iter().flatten().filter(ours) {
            let state = match &j["job_state"] {
                serde_json::Value::Array(a) => a.first().and_then(|s| s.as_str()),
                s => s.as_str(),
            }
            .unwrap_or("?")
            .to_owned();
            match number(&j["array_task_id"]) {
                Some(i) if j["array_task_string"].as_str().is_none_or(str::is_empty) => {
                    tasks.push((u32::try_from(i)?, state));
                }
                _ => {
                    // A pending remainder: one entry per index it holds.
                    let list = j["array_task_string"].as_str().unwrap_or_default();
                    for part in list.split('%').next().unwrap_or_default().split(',') {
                        let (a, b) = part.split_once('-').unwrap_or((part, part));
                        if let (Ok(a), Ok(b)) = (a.parse::<u32>(), b.parse::<u32>()) {
                            tasks.extend((a..=b).map(|i| (i, state.clone())));
                        }
                    }
                }
            }
        }
        tasks.sort();
        Ok(tasks)
    }
}

impl Drop for SlurmCluster {
    fn drop(&mut self) {
        let _ = Command::new(repo_root().join("scripts/slurm-down.sh"))
            .arg(self.dir.path())
            .status();
    }
}
