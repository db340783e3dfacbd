//! Kubernetes export against a real S3-compatible server (moto's, from PyPI, on loopback):
//! `hrl batch export ID --kubernetes` uploads the spec and the library and writes an Indexed
//! Job built from the typed API structs; running each pod's command (`hrl-server run` with the
//! Job's args and `$(JOB_COMPLETION_INDEX)` set) reads both from the store and writes outcomes
//! there that equal the same runs on the local backend, number for number. A library object
//! changed in the store is refused (DATA_LOSS) before it is used.

use std::net::TcpListener;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use hrl_client::BlockingClient;
use hrl_tests::{TestServer, python_bin, run, server_bin, venv_dir};
use k8s_openapi::api::batch::v1::Job;
use serde_json::{Value, json};

use crate::batches::{data_copy, free_space, str_of, write};

const BUCKET: &str = "hrl-test";

/// moto's S3 server on a free loopback port, killed when dropped.
struct S3Server {
    child: Child,
    port: u16,
}

impl S3Server {
    fn start() -> anyhow::Result<Self> {
        let port = TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
        let child = Command::new(venv_dir().join("bin/moto_server"))
            .args(["-H", "127.0.0.1", "-p", &port.to_string()])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .map_err(|e| anyhow::anyhow!("cannot start moto_server (make test-venv): {e}"))?;
        let server = Self { child, port };
        hrl_tests::wait_until(Duration::from_secs(30), "moto_server to listen", || {
            Ok(std::net::TcpStream::connect(("127.0.0.1", port)).is_ok())
        })?;
        server.python(&format!("s3.create_bucket(Bucket={BUCKET:?})"))?;
        Ok(server)
    }

    /// The AWS variables that point a client at this server.
    fn env(&self) -> Vec<(&'static str, String)> {
        let url = format!("http://127.0.0.1:{}", self.port);
        vec![
            ("AWS_ENDPOINT_URL", url.clone()),
            ("AWS_ENDPOINT", url),
            ("AWS_ALLOW_HTTP", "true".into()),
            ("AWS_ACCESS_KEY_ID", "test".into()),
            ("AWS_SECRET_ACCESS_KEY", "test".into()),
            ("AWS_REGION", "us-east-1".into()),
        ]
    }

    /// Runs `code` with boto3's client `s3` for this server; returns what it printed.
    fn python(&self, code: &str) -> anyhow::Result<String> {
        let script = format!(
            "import boto3, json\ns3 = boto3.client('s3', endpoint_url='http://127.0.0.1:{}', \
             aws_access_key_id='test', aws_secret_access_key='test', \
             region_name='us-east-1')\n{code}\n",
            self.port
        );
        let mut cmd = Command::new(python_bin()?);
        cmd.arg("-c").arg(script);
        Ok(run(cmd, None, Duration::from_secs(60))?.ok()?.stdout)
    }

    /// The object at `key` as JSON.
    fn json(&self, key: &str) -> anyhow::Result<Value> {
        let out = self.python(&format!(
            "print(s3.get_object(Bucket={BUCKET:?}, Key={key:?})['Body'].read().decode())"
        ))?;
        Ok(serde_json::from_str(out.trim())?)
    }
}

impl Drop for S3Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// What pod `index` of `job` runs, run here: the Job's args with the index, its env, the store.
fn run_pod(
    job: &Job,
    index: u32,
    s3: &S3Server,
    tmp: &Path,
) -> anyhow::Result<hrl_tests::CmdOutput> {
    let container = job
        .spec
        .as_ref()
        .and_then(|s| s.template.spec.as_ref())
        .and_then(|p| p.containers.first())
        .ok_or_else(|| anyhow::anyhow!("the Job has no container"))?;
    let index = index.to_string();
    let args: Vec<String> = container
        .args
        .iter()
        .flatten()
        .map(|a| a.replace("$(JOB_COMPLETION_INDEX)", &index))
        .collect();
    let mut cmd = Command::new(server_bin()?);
    cmd.args(&args).env("TMPDIR", tmp);
    for e in container.env.iter().flatten() {
        if let Some(v) = &e.value {
            cmd.env(&e.name, v);
        }
    }
    for (k, v) in s3.env() {
        cmd.env(k, v);
    }
    run(cmd, None, Duration::from_secs(120))
}

fn without_wall(mut v: Value) -> Value {
    if let Some(o) = v.as_object_mut() {
        o.remove("wall_secs");
    }
    v
}

#[test]
fn a_batch_exported_as_an_indexed_job_runs_through_s3() -> anyhow::Result<()> {
    let s3 = S3Server::start()?;
    let (data, _f) = data_copy()?;
    let work = tempfile::tempdir()?;
    let mut builder = TestServer::builder()
        .config(
            json!({ "batches": { "max_concurrent_runs": 2, "kubernetes": {
            "store": format!("s3://{BUCKET}/lab"), "image": "localhost/hrl-server:test",
            "parallelism": 2 } } }),
        )
        .data_dir(data.path());
    for (k, v) in s3.env() {
        builder = builder.env(k, &v);
    }
    let server = builder.start()?;
    let client = BlockingClient::connect(&server.url())?;

    let spec = json!({ "name": "k8s", "library": "tiny",
                       "runs": [free_space(0, 20), free_space(1, 20), free_space(2, 20)] });
    let file = write(work.path(), "spec.json", &spec)?;
    let b = server
        .hrl(&["--json", "batch", "submit", &file, "--watch"])?
        .ok()?
        .json()?;
    let id = str_of(&b["batch"], "id")?;
    let local = client.batch_results(&id, true)?;
    assert_eq!(local.runs.len(), 3, "{local:?}");

    let out = work.path().join("job.json");
    let out_s = out.to_string_lossy().into_owned();
    let summary = server
        .hrl(&[
            "--json",
            "batch",
            "export",
            &id,
            "--kubernetes",
            "--out",
            &out_s,
        ])?
        .ok()?
        .json()?;
    assert_eq!(summary["runs"], 3, "{summary}");
    let text = std::fs::read_to_string(&out)?;
    let job: Job = serde_json::from_str(&text)?;
    assert_eq!(
        serde_json::to_value(&job)?,
        serde_json::from_str::<Value>(&text)?,
        "round trip"
    );
    let v: Value = serde_json::from_str(&text)?;
    assert_eq!(v["kind"], "Job");
    assert_eq!(v["spec"]["completionMode"], "Indexed");
    assert_eq!(v["spec"]["completions"], 3);
    assert_eq!(v["spec"]["parallelism"], 2);
    assert_eq!(
        v["spec"]["template"]["spec"]["containers"][0]["image"],
        "localhost/hrl-server:test"
    );
    assert_eq!(
        summary["results_url"],
        format!("s3://{BUCKET}/lab/batches/{id}/results").as_str(),
        "{summary}"
    );

    // Each pod's command, run here, reads the spec and library from S3 and writes its outcome.
    let tmp = tempfile::tempdir()?;
    for i in 0..3 {
        run_pod(&job, i, &s3, tmp.path())?.ok()?;
    }
    for r in &local.runs {
        let outcome = s3.json(&format!("lab/batches/{id}/results/{}.json", r.index))?;
        let local_result: Value = serde_json::from_str(&r.result_json)?;
        assert_eq!(
            without_wall(outcome["result"].clone()),
            without_wall(local_result),
            "run {}",
            r.index
        );
    }

    // The same for a spec file that was never submitted: the library upload is reused.
    let exported = server
        .hrl(&["--json", "batch", "export", "--spec", &file, "--kubernetes"])?
        .ok()?
        .json()?;
    assert_eq!(exported["spec"]["completions"], 3, "{exported}");

    // A library object changed in the store is refused before it is used.
    let library_url = summary["library_url"]
        .as_str()
        .unwrap_or_default()
        .to_owned();
    let library_key = library_url
        .strip_prefix(&format!("s3://{BUCKET}/"))
        .unwrap_or_default()
        .to_owned();
    forged_digests_are_refused(&job, &s3, &library_key)?;
    s3.python(&format!(
        "s3.put_object(Bucket={BUCKET:?}, Key={:?}, Body=b'not the manifest')",
        format!("{library_key}/manifest.json")
    ))?;
    let fresh_tmp = tempfile::tempdir()?;
    let tampered = run_pod(&job, 0, &s3, fresh_tmp.path())?.failed()?;
    assert!(
        tampered.stderr.contains("sha256") && tampered.stderr.contains("manifest.json"),
        "{tampered}"
    );

    // Without a store the export says what to set.
    drop(client);
    drop(server);
    let bare = TestServer::builder().data_dir(data.path()).start()?;
    let refused = bare
        .hrl(&["--json", "batch", "export", &id, "--kubernetes"])?
        .failed()?;
    assert!(
        refused.stderr.contains("FAILED_PRECONDITION")
            && refused.stderr.contains("batches.kubernetes.store"),
        "{refused}"
    );
    Ok(())
}

/// Python that loads the digest of the upload `key` as `d` and defines `put(name, bytes)` and
/// `commit()`: a forger with write access to the bucket.
fn forger(key: &str) -> String {
    format!(
        "import hashlib\n\
         key = {key:?}\n\
         d = json.loads(s3.get_object(Bucket={BUCKET:?}, Key=key + '/DIGEST.json')['Body'].read())\n\
         def put(name, body):\n    s3.put_object(Bucket={BUCKET:?}, Key=key + '/' + name, Body=body)\n\
         def entry(path, body):\n    \
             return {{'path': path, 'size': len(body), 'sha256': hashlib.sha256(body).hexdigest()}}\n\
         def commit():\n    put('DIGEST.json', json.dumps(d).encode())\n"
    )
}

/// A pod whose library upload was forged by someone with write access to the bucket refuses
/// it (DATA_LOSS) before anything is written outside its own partial copy, whether the digest
/// names paths that escape the cache or keeps its claimed sha256 over a changed file.
fn forged_digests_are_refused(job: &Job, s3: &S3Server, library_key: &str) -> anyhow::Result<()> {
    let original = s3.python(&format!(
        "{}print(json.dumps({{'digest': d, 'manifest': s3.get_object(Bucket={BUCKET:?}, \
         Key=key + '/manifest.json')['Body'].read().decode()}}))",
        forger(library_key)
    ))?;
    let restore = || {
        s3.python(&format!(
            "{}o = json.loads({:?})\nd = o['digest']\nput('manifest.json', o['manifest'].encode())\ncommit()",
            forger(library_key),
            original.trim()
        ))
    };

    // A changed manifest (still valid JSON) whose digest entry was updated to match, under
    // the unchanged combined sha256 that the key promises.
    s3.python(&format!(
        "{}body = s3.get_object(Bucket={BUCKET:?}, Key=key + '/manifest.json')['Body'].read() + b' '\n\
         put('manifest.json', body)\n\
         d['files'] = [entry(f['path'], body) if f['path'] == 'manifest.json' else f for f in d['files']]\n\
         d['size'] = sum(f['size'] for f in d['files'])\n\
         commit()",
        forger(library_key)
    ))?;
    let tmp = tempfile::tempdir()?;
    let refused = run_pod(job, 0, s3, tmp.path())?.failed()?;
    assert!(
        refused.stderr.contains("its files give"),
        "a changed file under its claimed sha256: {refused}"
    );
    restore()?;

    // Entries that climb out of the cache or are absolute, their objects where a naive
    // download would fetch them; the claimed sha256 is the one the key promises.
    let outside = tempfile::tempdir()?;
    let pod_tmp = outside.path().join("pod");
    std::fs::create_dir(&pod_tmp)?;
    let absolute = outside.path().join("absolute.txt");
    let absolute_s = absolute.to_string_lossy().into_owned();
    let climbing = "../../../climbed.txt";
    s3.python(&format!(
        "{}body = b'written by a forged digest'\n\
         for path in [{climbing:?}, {absolute_s:?}]:\n    \
             d['files'].append(entry(path, body))\n    \
             for name in [path, path.lstrip('/'), path.replace('..', '%2E%2E')]:\n        \
                 put(name, body)\n\
         d['files'].sort(key=lambda f: f['path'])\n\
         commit()",
        forger(library_key)
    ))?;
    let refused = run_pod(job, 0, s3, &pod_tmp)?.failed()?;
    assert!(
        refused.stderr.contains("not a valid digest") && refused.stderr.contains("file path"),
        "escaping digest paths: {refused}"
    );
    let written: Vec<_> = walkdir_files(outside.path())?
        .into_iter()
        .filter(|f| {
            !f.starts_with(&pod_tmp)
                || f.file_name()
                    .is_some_and(|n| n == "climbed.txt" || n == "absolute.txt")
        })
        .collect();
    assert!(
        written.is_empty(),
        "the forged digest wrote outside its partial copy: {written:?}"
    );
    restore()?;
    Ok(())
}

/// Every file under `dir`, recursively.
fn walkdir_files(dir: &Path) -> anyhow::Result<Vec<std::path::PathBuf>> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir)? {
        let e = e?;
        if e.file_type()?.is_dir() {
            out.extend(walkdir_files(&e.path())?);
        } else {
            out.push(e.path());
        }
    }
    Ok(out)
}

/// A server whose artefacts live in the store (`server.artefact_store`).
fn s3_artefact_server(s3: &S3Server, data: &Path) -> anyhow::Result<TestServer> {
    let mut builder = TestServer::builder()
        .config(
            json!({ "server": { "artefact_store": format!("s3://{BUCKET}/art") },
                        "libraries": { "import_dirs": [] }, "jobs": { "workers": 2 } }),
        )
        .data_dir(data);
    for (k, v) in s3.env() {
        builder = builder.env(k, &v);
    }
    builder.start()
}

/// With `server.artefact_store` in S3, a trained library is in the store: a server whose local
/// copies are gone downloads and checks it, and one whose store object was changed refuses it.
#[test]
fn artefacts_in_s3_outlive_the_local_copies() -> anyhow::Result<()> {
    let s3 = S3Server::start()?;
    let data = tempfile::tempdir()?;
    let work = tempfile::tempdir()?;
    let mut first = s3_artefact_server(&s3, data.path())?;
    let spec = work.path().join("lib.json");
    std::fs::write(
        &spec,
        hrl_tests::tiny_library_spec("s3lib", 2, 200, 200, 100).to_string(),
    )?;
    let op = first
        .hrl(&[
            "--json",
            "behaviours",
            "train",
            "--spec",
            &spec.to_string_lossy(),
            "--watch",
        ])?
        .ok()?
        .json()?;
    let id = str_of(&op, "library_id")?;
    let evaluate = [
        "--json",
        "behaviours",
        "evaluate",
        &id,
        "--rollouts",
        "1",
        "--steps",
        "20",
    ];
    let digest = s3.json(&format!("art/libraries/{id}/DIGEST.json"))?;
    assert!(
        digest["files"].as_array().is_some_and(|f| !f.is_empty()),
        "{digest}"
    );
    first.terminate(Duration::from_secs(30))?;

    // The local copy is lost: the next server downloads it (verified) when it is used.
    let cached = data.path().join("libraries").join(&id);
    std::fs::remove_dir_all(&cached)?;
    let mut second = s3_artefact_server(&s3, data.path())?;
    let shown = second
        .hrl(&["--json", "behaviours", "show", &id])?
        .ok()?
        .json()?;
    assert_eq!(shown["state"], "OK", "{shown}");
    second.hrl(&evaluate)?.ok()?;
    assert!(
        cached.join("manifest.json").is_file(),
        "downloaded into the data dir"
    );
    second.terminate(Duration::from_secs(30))?;

    // A changed object in the store is refused (and the local copy no longer matches).
    std::fs::remove_dir_all(&cached)?;
    s3.python(&format!(
        "s3.put_object(Bucket={BUCKET:?}, Key={:?}, Body=b'{{}}')",
        format!("art/libraries/{id}/manifest.json")
    ))?;
    let third = s3_artefact_server(&s3, data.path())?;
    let refused = third.hrl(&evaluate)?.failed()?;
    assert!(
        refused.stderr.contains("DATA_LOSS") && refused.stderr.contains("sha256"),
        "{refused}"
    );
    third.assert_serving()
}
