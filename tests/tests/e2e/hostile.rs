//! The hostile-request corpus (`tests/corpus/hostile.json`): malformed, oversized and
//! malicious requests, sent through grpcurl (proto3 JSON, via reflection) or as raw protobuf
//! bytes on the wire. Every case must get its exact gRPC code and a message naming what is
//! wrong, the server must stay SERVING after each one, and at the end nothing half-created
//! may be left behind. The cases of `bad_input.rs` (typed requests through the generated stub)
//! are not repeated here.

use std::time::Duration;

use bytes::{Buf as _, BufMut as _};
use hrl_client::code_name;
use hrl_tests::TestServer;
use serde_json::Value;
use tonic::Code;
use tonic::codec::{Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};

const CORPUS: &str = "tests/corpus/hostile.json";

/// Sends and receives raw protobuf bytes, so that the corpus can put anything on the wire.
#[derive(Debug, Default, Clone, Copy)]
struct RawCodec;

impl Codec for RawCodec {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = RawCodec;
    type Decoder = RawCodec;
    fn encoder(&mut self) -> Self::Encoder {
        RawCodec
    }
    fn decoder(&mut self) -> Self::Decoder {
        RawCodec
    }
}

impl Encoder for RawCodec {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn encode(&mut self, item: Vec<u8>, dst: &mut EncodeBuf<'_>) -> Result<(), tonic::Status> {
        dst.put_slice(&item);
        Ok(())
    }
}

impl Decoder for RawCodec {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn decode(&mut self, src: &mut DecodeBuf<'_>) -> Result<Option<Vec<u8>>, tonic::Status> {
        let n = src.remaining();
        Ok(Some(src.copy_to_bytes(n).to_vec()))
    }
}

/// Expands `{"$repeat": [VALUE, N]}` (innermost first) and replaces the string `$ENV`.
fn expand(v: &Value, env: &str) -> anyhow::Result<Value> {
    Ok(match v {
        Value::String(s) if s == "$ENV" => Value::String(env.to_owned()),
        Value::Array(items) => Value::Array(
            items
                .iter()
                .map(|i| expand(i, env))
                .collect::<anyhow::Result<_>>()?,
        ),
        Value::Object(map) => {
            if let Some(spec) = map.get("$repeat") {
                let value = expand(&spec[0], env)?;
                let n = spec[1]
                    .as_u64()
                    .ok_or_else(|| anyhow::anyhow!("$repeat needs [VALUE, N]: {spec}"))?
                    as usize;
                match value {
                    Value::String(s) => Value::String(s.repeat(n)),
                    other => Value::Array(vec![other; n]),
                }
            } else {
                Value::Object(
                    map.iter()
                        .map(|(k, v)| Ok((k.clone(), expand(v, env)?)))
                        .collect::<anyhow::Result<_>>()?,
                )
            }
        }
        other => other.clone(),
    })
}

fn hex(s: &str) -> anyhow::Result<Vec<u8>> {
    anyhow::ensure!(s.len().is_multiple_of(2), "odd-length hex {s:?}");
    (0..s.len())
        .step_by(2)
        .map(|i| Ok(u8::from_str_radix(&s[i..i + 2], 16)?))
        .collect()
}

/// The bytes of a `wire` list: hex strings and `{"hex": H, "repeat": N}` runs.
fn wire_bytes(segments: &Value) -> anyhow::Result<Vec<u8>> {
    let mut out = Vec::new();
    for seg in segments.as_array().into_iter().flatten() {
        match seg {
            Value::String(h) => out.extend(hex(h)?),
            Value::Object(m) => {
                let chunk = hex(m["hex"].as_str().unwrap_or_default())?;
                for _ in 0..m["repeat"].as_u64().unwrap_or(1) {
                    out.extend_from_slice(&chunk);
                }
            }
            other => anyhow::bail!("bad wire segment {other}"),
        }
    }
    Ok(out)
}

/// grpcurl prints codes in Go's CamelCase (`InvalidArgument`).
fn go_code_name(canonical: &str) -> String {
    canonical
        .split('_')
        .map(|w| {
            let lower = w.to_ascii_lowercase();
            let mut c = lower.chars();
            c.next()
                .map(|f| f.to_ascii_uppercase().to_string() + c.as_str())
                .unwrap_or_default()
        })
        .collect()
}

/// What a case got back: its code name and message (empty for OK), plus stdout for OK calls.
struct Outcome {
    code: String,
    message: String,
    stdout: String,
}

fn via_grpcurl(server: &TestServer, case: &Value, env: &str) -> anyhow::Result<Outcome> {
    let body = expand(&case["request"], env)?.to_string();
    let cwd = tempfile::tempdir()?;
    let mut cmd = std::process::Command::new(hrl_tests::grpcurl_bin()?);
    cmd.args(["-plaintext", "-max-time", "30", "-max-msg-sz", "67108864"]);
    if let Some(md) = case["metadata"].as_object() {
        for (k, v) in md {
            cmd.arg("-H")
                .arg(format!("{k}: {}", v.as_str().unwrap_or_default()));
        }
    }
    cmd.args(["-d", "@", &server.addr()])
        .arg(case["method"].as_str().unwrap_or_default())
        .current_dir(cwd.path());
    let out = hrl_tests::run(cmd, Some(body.as_bytes()), Duration::from_secs(60))?;
    if out.success() {
        return Ok(Outcome {
            code: "OK".into(),
            message: String::new(),
            stdout: out.stdout,
        });
    }
    // grpcurl: "ERROR:\n  Code: InvalidArgument\n  Message: ...".
    let field = |name: &str| {
        out.stderr.lines().find_map(|l| {
            l.trim()
                .strip_prefix(name)
                .map(str::trim)
                .map(str::to_owned)
        })
    };
    let Some(code) = field("Code:") else {
        anyhow::bail!("grpcurl failed without a gRPC status (a client-side error?): {out}");
    };
    Ok(Outcome {
        code,
        message: field("Message:").unwrap_or_default(),
        stdout: out.stdout,
    })
}

async fn via_wire(server: &TestServer, case: &Value) -> anyhow::Result<Outcome> {
    let bytes = wire_bytes(&case["wire"])?;
    let channel = tonic::transport::Endpoint::from_shared(server.url())?
        .connect()
        .await?;
    let mut grpc = tonic::client::Grpc::new(channel)
        .max_decoding_message_size(64 << 20)
        .max_encoding_message_size(64 << 20);
    grpc.ready().await?;
    let path: tonic::codegen::http::uri::PathAndQuery =
        format!("/{}", case["method"].as_str().unwrap_or_default()).parse()?;
    let mut request = tonic::Request::new(bytes);
    if let Some(md) = case["metadata"].as_object() {
        for (k, v) in md {
            let key: tonic::metadata::MetadataKey<tonic::metadata::Ascii> = k.parse()?;
            request
                .metadata_mut()
                .insert(key, v.as_str().unwrap_or_default().parse()?);
        }
    }
    Ok(match grpc.unary(request, path, RawCodec).await {
        Ok(_) => Outcome {
            code: "OK".into(),
            message: String::new(),
            stdout: String::new(),
        },
        Err(s) => Outcome {
            code: code_name(s.code()).to_owned(),
            message: s.message().to_owned(),
            stdout: String::new(),
        },
    })
}

fn load_corpus() -> anyhow::Result<Value> {
    let path = hrl_tests::repo_root().join(CORPUS);
    let text = std::fs::read_to_string(&path)?;
    Ok(serde_json::from_str(&text)?)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_corpus_gets_clear_errors_and_the_server_survives() -> anyhow::Result<()> {
    let corpus = load_corpus()?;
    let cases = corpus["cases"].as_array().cloned().unwrap_or_default();
    anyhow::ensure!(
        cases.len() >= 30,
        "the corpus has only {} cases",
        cases.len()
    );
    let server = TestServer::builder()
        .config(corpus["config"].clone())
        .start()?;
    let client = server.client().await?;
    let env = client
        .create_environment(hrl_client::proto::CreateEnvironmentRequest {
            arena: Some(hrl_client::builtin_arena("free")),
            gear: 150,
            seed: 9,
            contact_forces: false,
            ..Default::default()
        })
        .await?
        .id;

    let mut failures = Vec::new();
    for case in &cases {
        let name = case["name"].as_str().unwrap_or("?");
        let want = case["code"].as_str().unwrap_or("?");
        let got = match case["via"].as_str() {
            Some("grpcurl") => tokio::task::block_in_place(|| via_grpcurl(&server, case, &env)),
            Some("wire") => via_wire(&server, case).await,
            other => Err(anyhow::anyhow!("unknown via {other:?}")),
        };
        let got = match got {
            Ok(g) => g,
            Err(e) => {
                failures.push(format!("{name}: {e:#}"));
                continue;
            }
        };
        let want_name = match case["via"].as_str() {
            Some("grpcurl") if want != "OK" => go_code_name(want),
            _ => want.to_owned(),
        };
        if got.code != want_name {
            failures.push(format!(
                "{name}: expected {want}, got {} {:?}",
                got.code, got.message
            ));
        }
        for needle in case["contains"].as_array().into_iter().flatten() {
            let needle = needle.as_str().unwrap_or_default();
            if !got.message.contains(needle) {
                failures.push(format!(
                    "{name}: message lacks {needle:?}: {:?}",
                    got.message
                ));
            }
        }
        if case["cleanup"].as_str() == Some("DeleteEnvironment") && got.code == "OK" {
            let created: Value = serde_json::from_str(&got.stdout)?;
            client
                .delete_environment(created["id"].as_str().unwrap_or_default())
                .await?;
        }
        if let Err(e) = tokio::task::block_in_place(|| server.assert_serving()) {
            anyhow::bail!("the server stopped serving after case {name:?}: {e:#}");
        }
    }
    anyhow::ensure!(
        failures.is_empty(),
        "{} of {} corpus cases failed:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );

    // Still works, and nothing was half-created.
    let out = client
        .step(&env, vec![vec![0.3; 8]; 5], false, true)
        .await?;
    anyhow::ensure!(out.transitions.len() == 1);
    let live = client.list_environments().await?;
    anyhow::ensure!(
        live.len() == 1 && live[0].id == env,
        "live after the corpus: {live:?}"
    );
    anyhow::ensure!(
        client.list_operations().await?.is_empty(),
        "an operation was started"
    );
    Ok(())
}

#[test]
fn corpus_file_is_well_formed() -> anyhow::Result<()> {
    let corpus = load_corpus()?;
    let mut names = std::collections::BTreeSet::new();
    for case in corpus["cases"].as_array().into_iter().flatten() {
        let name = case["name"].as_str().unwrap_or_default();
        anyhow::ensure!(
            names.insert(name.to_owned()),
            "duplicate case name {name:?}"
        );
        let code = case["code"].as_str().unwrap_or_default();
        anyhow::ensure!(
            (0..17).map(Code::from_i32).any(|c| code_name(c) == code),
            "{name}: unknown code {code:?}"
        );
        match case["via"].as_str() {
            Some("grpcurl") => anyhow::ensure!(case["request"].is_object(), "{name}: no request"),
            Some("wire") => {
                wire_bytes(&case["wire"])?;
            }
            other => anyhow::bail!("{name}: unknown via {other:?}"),
        }
    }
    anyhow::ensure!(names.len() >= 30, "only {} cases", names.len());
    assert_eq!(go_code_name("INVALID_ARGUMENT"), "InvalidArgument");
    assert_eq!(go_code_name("NOT_FOUND"), "NotFound");
    Ok(())
}
