"""hrl.client.Client against a running hrl-server that imported the pretrained gear150 library:
libraries, an environment's life, typed errors, an agent exploring the cross arena (watched to
the end), a short navigation, and a tiny batch (watched, its results read); with --auth, bearer
tokens against a server that requires one. Prints one JSON summary line; exits non-zero on a
failure.

Usage: python python/tests/test_client.py HOST:PORT [--auth HOST:PORT TOKEN]
       (with python/ on sys.path or hrl installed)
"""

import argparse
import hashlib
import json
import math
import os
import tempfile

import hrl
from hrl.client import Client, HrlError, InvalidArgument, NotFound, Unauthenticated, Unavailable
from hrl.v1 import experiments_pb2 as ex
from hrl.v1 import operations_pb2 as ops


def expect(error: type, f, *args) -> str:
    """Calls f(*args), which must raise `error`; returns the error's text."""
    try:
        f(*args)
    except error as e:
        assert isinstance(e, HrlError) and e.code.name in str(e), repr(e)
        return str(e)
    raise AssertionError(f"{getattr(f, '__name__', f)}{args}: no {error.__name__}")


def environments(c: Client) -> dict:
    e = c.create_environment("free", seed=1)
    assert e.id in [x.id for x in c.list_environments()]
    reset = c.reset_environment(e.id, seed=3)
    stepped = c.step_environment(e.id, [[0.2] * 8] * 5)
    state = c.get_environment_state(e.id)
    assert list(state.observation.low) == list(stepped.transitions[-1].observation.low)
    bad_action = expect(InvalidArgument, c.step_environment, e.id, [[0.0] * 7])
    c.delete_environment(e.id)
    assert e.id not in [x.id for x in c.list_environments()]
    return {
        "reset_obs_dims": len(reset.observation.low),
        "transitions": len(stepped.transitions),
        "steps": stepped.steps,
        "deleted": True,
        "invalid_argument": bad_action,
        "not_found_after_delete": expect(NotFound, c.step_environment, e.id, [[0.0] * 8]),
    }


def agent(c: Client) -> dict:
    env = c.create_environment("cross", seed=2)
    a = c.create_agent("gear150", env.id)
    assert a.arena == "cross" and a.env_live, a
    op = c.explore(a.id, budget=300)
    assert op.kind == "explore", op
    snaps = list(c.watch(op))
    last = snaps[-1]
    assert all(not s.done for s in snaps[:-1]) and last.done, [s.done for s in snaps]
    assert last.state == ops.OPERATION_STATE_SUCCEEDED, last
    assert c.wait(op.id) == c.get_operation(op.id)  # done: one snapshot, the same as Get
    assert op.id in [o.id for o in c.list_operations(page_size=1)]  # every page followed
    graph = c.get_graph(a.id)
    with tempfile.TemporaryDirectory() as d:
        event_files = c.download_tensorboard(op, d)
        event_bytes = [os.path.getsize(f) for f in event_files]
    events = list(c.navigate(a.id, graph.x + 1.0, graph.y, max_steps=40, direct=True))
    result = events[-1].result
    assert events[-1].WhichOneof("event") == "result", events[-1]
    assert all(e.WhichOneof("event") == "step" for e in events[:-1])
    # The call starts at navigate(), so bad arguments fail there, before any next().
    expect(NotFound, c.navigate, "ag-doesnotexist", 1.0, 1.0)
    expect(InvalidArgument, c.navigate, a.id, float("nan"), 0.0)
    short = c.navigate_to(a.id, graph.x, graph.y + 1.0, max_steps=10, direct=True,
                          video={"width": 160, "height": 120, "stride": 4})
    assert short.steps <= 10, short
    video = videos(c, a.id, short)
    c.delete_agent(a.id)
    c.delete_operation(op.id)
    c.delete_environment(env.id)
    expect(NotFound, c.get_agent, a.id)
    return {
        "agent_arena": a.arena,
        "snapshots": len(snaps),
        "last_done": last.done,
        "last_state": ops.OperationState.Name(last.state),
        "env_steps": [s.progress.env_steps for s in snaps],
        "result": json.loads(last.result_json),
        "visited": graph.counts.visited,
        "svg": "<svg" in graph.svg,
        "navigate_steps": len(events) - 1,
        "navigate_status": result.status,
        "navigate_result_steps": result.steps,
        "video": video,
        "tensorboard_files": len(event_files),
        "tensorboard_bytes": event_bytes,
    }


def videos(c: Client, agent_id: str, result) -> dict:
    """The navigation's video: listed with its agent, downloaded whole, then deleted."""
    assert result.HasField("video"), result
    v = result.video
    assert v.id in [x.id for x in c.list_videos(agent_id=agent_id)]
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "leg.mp4")
        record = c.download_video(v.id, path)
        data = open(path, "rb").read()
        left = os.listdir(d)
    c.delete_video(v)
    return {
        "frames": record.frames,
        "steps": result.steps,
        "stride": record.stride,
        "size": [record.width, record.height],
        "bytes_match": len(data) == record.size_bytes,
        "sha256_match": hashlib.sha256(data).hexdigest() == record.sha256,
        "mp4": data[4:8] == b"ftyp",
        "files_left": left,
        "not_found_after_delete": expect(NotFound, c.download_video, v.id, "/tmp/never.mp4"),
        "listed_after_delete": v.id in [x.id for x in c.list_videos()],
    }


def batch(c: Client) -> dict:
    spec = {"name": "py-client", "library": "gear150",
            "runs": [{"task": "free_space", "seed": 0,
                      "overrides": {"episodes": 1, "episode_steps": 20}}]}
    b = c.submit_batch(spec)
    snaps = list(c.watch_batch(b))
    last = snaps[-1]
    assert last.done and last.state == ex.BATCH_STATE_SUCCEEDED, last
    results = c.batch_results(b)
    assert b.id in [x.id for x in c.list_batches(page_size=1)]
    run = results.runs[0]
    # Nothing failed: a retry queues nothing and returns the batch as it is.
    retried = c.retry_batch(b)
    assert retried.done and retried.runs[0].attempts == 1, retried
    c.delete_batch(b)
    return {
        "snapshots": len(snaps),
        "last_done": last.done,
        "state": ex.BatchState.Name(last.state),
        "runs": len(results.runs),
        "env_steps": run.env_steps,
        "normalised_distance_finite": math.isfinite(run.metrics["normalised_distance"]),
        "table_has_task": "free_space" in results.table_text,
        "bad_spec": expect(InvalidArgument, c.submit_batch, {"runz": []}),
        "not_found_after_delete": expect(NotFound, c.get_batch, b.id),
    }


def auth(address: str, token: str) -> dict:
    with Client(address) as anonymous, Client(address, token=token + "x") as wrong:
        said = {"missing": expect(Unauthenticated, anonymous.list_libraries),
                "wrong": expect(Unauthenticated, wrong.list_environments)}
    with Client(address, token=token) as c:
        said["right_lists"] = len(c.list_environments())
        said["right_stream"] = expect(NotFound, lambda: list(c.watch("op-doesnotexist")))
    return said


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("address")
    parser.add_argument("--auth", nargs=2, metavar=("ADDRESS", "TOKEN"))
    args = parser.parse_args()
    address = args.address
    assert hrl.Client is Client and hrl.HrlError is HrlError
    with Client(address) as c:
        libraries = {lib.id: lib for lib in c.list_libraries()}
        assert "gear150" in libraries, list(libraries)
        unknown = "env-doesnotexist"
        summary = {
            "libraries": sorted(libraries),
            "gear150_behaviours": len(libraries["gear150"].behaviours),
            "environment": environments(c),
            "not_found": expect(NotFound, c.get_environment_state, unknown),
            "not_found_names_id": unknown in expect(NotFound, c.get_environment_state, unknown),
            "watch_unknown": expect(NotFound, lambda: list(c.watch("op-doesnotexist"))),
            "agent": agent(c),
            "batch": batch(c),
        }
    with Client("127.0.0.1:1", timeout=2.0) as dead:
        summary["unavailable"] = expect(Unavailable, dead.list_libraries)
    if args.auth:
        summary["auth"] = auth(*args.auth)
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
