//! The `hrl` command-line tool against a real server (the scripting contract of DESIGN §6).

use hrl_tests::{TestServer, random_actions};
use serde_json::Value;

fn write_json(dir: &tempfile::TempDir, name: &str, v: &Value) -> anyhow::Result<String> {
    let p = dir.path().join(name);
    std::fs::write(&p, serde_json::to_vec(v)?)?;
    Ok(p.to_string_lossy().into_owned())
}

fn as_u64(v: &Value, key: &str) -> anyhow::Result<u64> {
    v[key]
        .as_u64()
        .ok_or_else(|| anyhow::anyhow!("{key} is not an unsigned integer in {v}"))
}

#[test]
fn json_create_step_list_delete() -> anyhow::Result<()> {
    let server = TestServer::start()?;
    let dir = tempfile::tempdir()?;

    let health = server.hrl(&["--json", "health"])?.ok()?.json()?;
    assert_eq!(health["status"], "SERVING", "{health}");

    let env = server
        .hrl(&["--json", "env", "create", "--arena", "cross", "--seed", "5"])?
        .ok()?
        .json()?;
    let id = env["id"].as_str().unwrap_or_default().to_owned();
    assert!(!id.is_empty(), "no id in {env}");
    assert_eq!(env["arena"], "cross");
    assert_eq!(env["gear"], 150);
    assert_eq!(env["seed"], 5);
    assert_eq!(env["layout"]["action_dim"], 8);
    let low_dim = env["layout"]["low"].as_array().map_or(0, Vec::len);
    assert_eq!(low_dim, 27);

    // Step from a JSON file.
    let actions = serde_json::to_value(random_actions(12, 8, 11))?;
    let file = write_json(&dir, "actions.json", &actions)?;
    let out = server
        .hrl(&["--json", "env", "step", &id, "--actions", &file])?
        .ok()?
        .json()?;
    let transitions = out["transitions"].as_array().cloned().unwrap_or_default();
    assert_eq!(transitions.len(), 12, "{out}");
    assert_eq!(as_u64(&out, "steps")?, 12);
    for t in &transitions {
        assert_eq!(
            t["observation"]["low"].as_array().map_or(0, Vec::len),
            low_dim
        );
        assert_eq!(t["observation"]["mid"].as_array().map_or(0, Vec::len), 7);
        assert_eq!(t["observation"]["high"].as_array().map_or(0, Vec::len), 2);
        assert!(t.get("raw").is_none(), "raw only with --raw: {t}");
        assert!(t["fell"].is_boolean());
    }

    // Step from stdin with --raw.
    let stdin = serde_json::to_vec(&random_actions(3, 8, 12))?;
    let out = server
        .hrl_stdin(
            &["--json", "env", "step", &id, "--actions", "-", "--raw"],
            Some(&stdin),
        )?
        .ok()?
        .json()?;
    assert_eq!(as_u64(&out, "steps")?, 15);
    let t0 = &out["transitions"][0];
    assert_eq!(t0["raw"]["qpos"].as_array().map_or(0, Vec::len), 15, "{t0}");
    assert_eq!(t0["raw"]["qvel"].as_array().map_or(0, Vec::len), 14, "{t0}");

    // Reset to a given state and read it back.
    let qpos = "0.5,-0.25,0.6,1,0,0,0,0,0.8,0,-0.8,0,-0.8,0,0.8";
    let qvel = "0,0,0,0,0,0,0,0,0,0,0,0,0,0";
    let reset = server
        .hrl(&[
            "--json", "env", "reset", &id, "--qpos", qpos, "--qvel", qvel,
        ])?
        .ok()?
        .json()?;
    let got: Vec<f64> = serde_json::from_value(reset["raw"]["qpos"].clone())?;
    let want: Vec<f64> = qpos.split(',').map(str::parse).collect::<Result<_, _>>()?;
    assert_eq!(got, want, "{reset}");
    assert_eq!(
        reset["observation"]["high"],
        serde_json::json!([0.5, -0.25])
    );

    // List (JSON and table) shows it with its counters.
    let list = server.hrl(&["--json", "env", "list"])?.ok()?.json()?;
    let envs = list["environments"].as_array().cloned().unwrap_or_default();
    let listed = envs
        .iter()
        .find(|e| e["id"] == id.as_str())
        .ok_or_else(|| anyhow::anyhow!("{id} not in {list}"))?;
    assert_eq!(as_u64(listed, "steps")?, 15);
    let table = server.hrl(&["env", "list"])?.ok()?;
    assert!(table.stdout.contains(&id), "{table}");
    assert!(table.stdout.contains("cross"), "{table}");

    // Delete, then it is gone.
    let deleted = server
        .hrl(&["--json", "env", "delete", &id])?
        .ok()?
        .json()?;
    assert_eq!(deleted["deleted"], id.as_str());
    let list = server.hrl(&["--json", "env", "list"])?.ok()?.json()?;
    assert_eq!(list["environments"], serde_json::json!([]), "{list}");
    server.assert_serving()
}

#[test]
fn human_output_and_map_file() -> anyhow::Result<()> {
    let server = TestServer::start()?;
    let dir = tempfile::tempdir()?;

    let health = server.hrl(&["health"])?.ok()?;
    assert_eq!(health.stdout.trim(), "SERVING", "{health}");

    // Human `create` prints the id alone, so `ID=$(hrl env create ...)` works in scripts.
    let created = server
        .hrl(&["env", "create", "--arena", "free", "--gear", "30"])?
        .ok()?;
    let id = created.stdout.trim().to_owned();
    assert!(
        !id.is_empty() && !id.contains(char::is_whitespace),
        "{created}"
    );

    let map = dir.path().join("tiny.map");
    std::fs::write(&map, "11111\n1r0g1\n11111\n")?;
    let maze = server
        .hrl(&[
            "env",
            "create",
            "--map",
            &map.to_string_lossy(),
            "--seed",
            "2",
        ])?
        .ok()?;
    let maze_id = maze.stdout.trim().to_owned();

    let table = server.hrl(&["env", "list"])?.ok()?;
    assert!(table.stdout.contains(&id), "{table}");
    assert!(table.stdout.contains(&maze_id), "{table}");
    assert!(table.stdout.contains("custom-maze"), "{table}");

    let file = dir.path().join("a.json");
    std::fs::write(&file, serde_json::to_vec(&random_actions(4, 8, 1))?)?;
    let step = server
        .hrl(&[
            "env",
            "step",
            &maze_id,
            "--actions",
            &file.to_string_lossy(),
        ])?
        .ok()?;
    assert!(step.stdout.contains("steps 4"), "{step}");

    let deleted = server.hrl(&["env", "delete", &id])?.ok()?;
    assert!(deleted.stdout.contains(&id), "{deleted}");
    Ok(())
}

#[test]
fn errors_exit_non_zero_with_the_grpc_code_on_stderr() -> anyhow::Result<()> {
    let server = TestServer::start()?;

    let missing = server
        .hrl(&["--json", "env", "delete", "no-such-env"])?
        .failed()?;
    assert!(missing.stderr.contains("NOT_FOUND"), "{missing}");
    assert!(missing.stderr.contains("no-such-env"), "{missing}");
    assert!(
        missing.stdout.trim().is_empty(),
        "--json prints nothing on stdout on error: {missing}"
    );

    let bad_arena = server
        .hrl(&["env", "create", "--arena", "atlantis"])?
        .failed()?;
    assert!(bad_arena.stderr.contains("INVALID_ARGUMENT"), "{bad_arena}");
    assert!(bad_arena.stderr.contains("arena"), "{bad_arena}");

    let bad_gear = server
        .hrl(&["env", "create", "--arena", "free", "--gear", "77"])?
        .failed()?;
    assert!(bad_gear.stderr.contains("INVALID_ARGUMENT"), "{bad_gear}");
    assert!(bad_gear.stderr.contains("gear"), "{bad_gear}");

    let env = server.hrl(&["env", "create", "--arena", "free"])?.ok()?;
    let id = env.stdout.trim().to_owned();
    let short = server
        .hrl_stdin(
            &["env", "step", &id, "--actions", "-"],
            Some(b"[[0.1, 0.2]]"),
        )?
        .failed()?;
    assert!(short.stderr.contains("INVALID_ARGUMENT"), "{short}");
    assert!(short.stderr.contains("actions"), "{short}");

    // Malformed JSON never reaches the server; the CLI says which flag was wrong.
    let garbage = server
        .hrl_stdin(&["env", "step", &id, "--actions", "-"], Some(b"not json"))?
        .failed()?;
    assert!(garbage.stderr.contains("--actions"), "{garbage}");

    // Nothing listening: a clear connection error, not a panic.
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let mut cmd = std::process::Command::new(hrl_tests::cli_bin()?);
    cmd.args([
        "--server",
        &format!("http://127.0.0.1:{port}"),
        "env",
        "list",
    ]);
    let dead = hrl_tests::run(cmd, None, hrl_tests::COMMAND_TIMEOUT)?.failed()?;
    assert!(dead.stderr.contains("cannot connect"), "{dead}");
    assert!(!dead.stderr.contains("panicked"), "{dead}");
    server.assert_serving()
}

/// A reader that closes the pipe early (`hrl --json ... | head`) ends the CLI quietly with
/// exit code 0, never a "Broken pipe" panic; under `--json` an error is one JSON document on
/// stderr with its gRPC code.
#[test]
fn closed_pipes_end_quietly_and_json_errors_are_json() -> anyhow::Result<()> {
    use std::io::Read as _;
    let server = TestServer::start()?;
    let dir = tempfile::tempdir()?;
    let env = server
        .hrl(&["--json", "env", "create", "--arena", "cross"])?
        .ok()?
        .json()?;
    let id = env["id"].as_str().unwrap_or_default().to_owned();
    // Far more than a pipe holds (64 KiB), so the CLI is still writing when the reader goes.
    let actions = write_json(
        &dir,
        "a.json",
        &serde_json::to_value(random_actions(3000, 8, 1))?,
    )?;
    let mut child = std::process::Command::new(hrl_tests::cli_bin()?)
        .args([
            "--server",
            &server.url(),
            "--json",
            "env",
            "step",
            &id,
            "--actions",
            &actions,
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()?;
    let mut stdout = child
        .stdout
        .take()
        .ok_or_else(|| anyhow::anyhow!("no stdout"))?;
    let mut first = [0u8; 16];
    stdout.read_exact(&mut first)?;
    drop(stdout);
    let out = child.wait_with_output()?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{:?}: {stderr}", out.status);
    assert!(!stderr.contains("panicked"), "{stderr}");

    // `--gymnasium`: Ant-v5's semantics, described and carried by every transition.
    let gym = server
        .hrl(&[
            "--json",
            "env",
            "create",
            "--arena",
            "free",
            "--gymnasium",
            "--contact-forces",
        ])?
        .ok()?
        .json()?;
    assert_eq!(gym["reward"], "REWARD_KIND_ANT_V5", "{gym}");
    assert_eq!(gym["fall_handling"], "FALL_HANDLING_TERMINATE", "{gym}");
    assert_eq!(gym["dt"], 0.05, "{gym}");
    assert_eq!(
        gym["observation_space"]["shape"],
        serde_json::json!([105]),
        "{gym}"
    );
    let gym_id = gym["id"].as_str().unwrap_or_default().to_owned();
    let few = write_json(
        &dir,
        "few.json",
        &serde_json::to_value(random_actions(3, 8, 2))?,
    )?;
    let stepped = server
        .hrl(&["--json", "env", "step", &gym_id, "--actions", &few])?
        .ok()?
        .json()?;
    let t0 = &stepped["transitions"][0];
    assert!(
        t0["reward"].is_number() && t0["terminated"] == false,
        "{t0}"
    );
    assert!(t0["reward_terms"]["reward_survive"] == 1.0, "{t0}");

    let failed = server
        .hrl(&["--json", "env", "delete", "env-nope"])?
        .failed()?;
    let error: Value = serde_json::from_str(failed.stderr.trim())?;
    assert_eq!(error["error"]["code"], "NOT_FOUND", "{error}");
    assert!(
        error["error"]["message"]
            .as_str()
            .is_some_and(|m| m.contains("env-nope")),
        "{error}"
    );
    assert!(failed.stdout.is_empty(), "{failed}");
    Ok(())
}
