//! grpcurl with no .proto at hand (it runs in an empty temp dir): everything it knows comes
//! from server reflection, exactly as a user poking at a deployed server would see it.

use hrl_tests::TestServer;
use serde_json::Value;

fn parse(out: &hrl_tests::CmdOutput) -> anyhow::Result<Value> {
    out.json()
}

#[test]
fn reflection_lists_and_describes_services() -> anyhow::Result<()> {
    let server = TestServer::start()?;
    let addr = server.addr();

    let list = server.grpcurl(&[&addr, "list"])?.ok()?;
    let services: Vec<&str> = list.stdout.lines().map(str::trim).collect();
    for want in ["hrl.v1.EnvironmentService", "grpc.health.v1.Health"] {
        assert!(services.contains(&want), "{want} not listed: {list}");
    }
    assert!(
        services.iter().any(|s| s.starts_with("grpc.reflection.")),
        "no reflection service listed: {list}"
    );

    let methods = server
        .grpcurl(&[&addr, "list", "hrl.v1.EnvironmentService"])?
        .ok()?;
    for m in [
        "CreateEnvironment",
        "ResetEnvironment",
        "StepEnvironment",
        "GetEnvironmentState",
        "ListEnvironments",
        "DeleteEnvironment",
        "ListArenas",
        "RenderEnvironment",
    ] {
        let full = format!("hrl.v1.EnvironmentService.{m}");
        assert!(
            methods.stdout.lines().any(|l| l.trim() == full),
            "{full} missing: {methods}"
        );
    }

    let service = server
        .grpcurl(&[&addr, "describe", "hrl.v1.EnvironmentService"])?
        .ok()?;
    assert!(service.stdout.contains("is a service"), "{service}");
    assert!(
        service
            .stdout
            .contains("rpc StepEnvironment ( .hrl.v1.StepEnvironmentRequest ) returns ( .hrl.v1.StepEnvironmentResponse )"),
        "{service}"
    );
    let message = server
        .grpcurl(&[&addr, "describe", "hrl.v1.StepEnvironmentRequest"])?
        .ok()?;
    assert!(
        message
            .stdout
            .contains("repeated .hrl.v1.Action actions = 2"),
        "{message}"
    );
    assert!(message.stdout.contains("bool include_raw = 3"), "{message}");
    Ok(())
}

#[test]
fn health_check_via_grpcurl() -> anyhow::Result<()> {
    let server = TestServer::start()?;
    let addr = server.addr();
    let all = server
        .grpcurl(&[&addr, "grpc.health.v1.Health/Check"])?
        .ok()?;
    assert_eq!(parse(&all)?["status"], "SERVING", "{all}");
    let env = server
        .grpcurl(&[
            "-d",
            r#"{"service": "hrl.v1.EnvironmentService"}"#,
            &addr,
            "grpc.health.v1.Health/Check",
        ])?
        .ok()?;
    assert_eq!(parse(&env)?["status"], "SERVING", "{env}");
    let unknown = server
        .grpcurl(&[
            "-d",
            r#"{"service": "no.such.Service"}"#,
            &addr,
            "grpc.health.v1.Health/Check",
        ])?
        .failed()?;
    assert!(unknown.stderr.contains("NotFound"), "{unknown}");
    Ok(())
}

#[test]
fn create_and_step_with_json() -> anyhow::Result<()> {
    let server = TestServer::start()?;
    let addr = server.addr();

    let created = server
        .grpcurl(&[
            "-d",
            r#"{"arena": {"builtin": "cross"}, "gear": 150, "seed": "3"}"#,
            &addr,
            "hrl.v1.EnvironmentService/CreateEnvironment",
        ])?
        .ok()?;
    let env = parse(&created)?;
    let id = env["id"].as_str().unwrap_or_default().to_owned();
    assert!(!id.is_empty(), "{created}");
    assert_eq!(env["arena"], "cross", "{created}");
    // proto3 JSON: uint64 as a string, lowerCamelCase names.
    assert_eq!(env["seed"], "3", "{created}");
    assert_eq!(env["layout"]["actionDim"], 8, "{created}");
    assert_eq!(env["layout"]["nq"], 15, "{created}");

    let body = serde_json::json!({
        "id": id,
        "actions": [
            {"values": [0.5, -0.5, 0.5, -0.5, 0.5, -0.5, 0.5, -0.5]},
            {"values": [0, 0, 0, 0, 0, 0, 0, 0]},
            {"values": [1, 1, 1, 1, -1, -1, -1, -1]}
        ],
        "includeRaw": true
    })
    .to_string();
    let stepped = server
        .grpcurl(&[
            "-d",
            &body,
            &addr,
            "hrl.v1.EnvironmentService/StepEnvironment",
        ])?
        .ok()?;
    let resp = parse(&stepped)?;
    let transitions = resp["transitions"].as_array().cloned().unwrap_or_default();
    assert_eq!(transitions.len(), 3, "{stepped}");
    assert_eq!(resp["steps"], "3", "{stepped}");
    for t in &transitions {
        assert_eq!(
            t["observation"]["low"].as_array().map_or(0, Vec::len),
            27,
            "{t}"
        );
        assert_eq!(
            t["observation"]["high"].as_array().map_or(0, Vec::len),
            2,
            "{t}"
        );
        assert_eq!(t["raw"]["qpos"].as_array().map_or(0, Vec::len), 15, "{t}");
    }

    let state = server
        .grpcurl(&[
            "-d",
            &serde_json::json!({ "id": id }).to_string(),
            &addr,
            "hrl.v1.EnvironmentService/GetEnvironmentState",
        ])?
        .ok()?;
    assert_eq!(parse(&state)?["steps"], "3", "{state}");

    let listed = server
        .grpcurl(&[&addr, "hrl.v1.EnvironmentService/ListEnvironments"])?
        .ok()?;
    assert!(listed.stdout.contains(&id), "{listed}");

    let bad = server
        .grpcurl(&[
            "-d",
            r#"{"id": "nope", "actions": [{"values": [0,0,0,0,0,0,0,0]}]}"#,
            &addr,
            "hrl.v1.EnvironmentService/StepEnvironment",
        ])?
        .failed()?;
    assert!(bad.stderr.contains("NotFound"), "{bad}");
    assert!(bad.stderr.contains("nope"), "{bad}");

    server
        .grpcurl(&[
            "-d",
            &serde_json::json!({ "id": id }).to_string(),
            &addr,
            "hrl.v1.EnvironmentService/DeleteEnvironment",
        ])?
        .ok()?;
    Ok(())
}
