"""What one request's JSON spec costs the server in memory (issue 34: at most 4x its size).

For each case the bench starts a fresh hrl-server (the binary given), sends a small request of
the same kind, takes its RSS once it is steady, sends one request, and reads the peak RSS
(VmHWM) afterwards. It prints the peak's rise over the baseline against the request's size.
Each case is near the default limits (limits.max_spec_bytes 1 MiB compact, four times that as
sent, limits.max_batch_bytes 4 MiB, limits.max_actions_per_step 10,000).

Usage: python python/bench/spec_memory_bench.py PATH/TO/hrl-server

The server turns transparent huge pages off for itself (with them, RSS grew in 2 MiB steps),
so the rise counts the pages the request touches.
"""
import os
import re
import socket
import subprocess
import sys
import tempfile
import time

import hrl

MIB = 1 << 20


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def status(pid: int, key: str) -> int:
    with open(f"/proc/{pid}/status") as f:
        return int(re.search(rf"^{key}:\s+(\d+) kB", f.read(), re.M).group(1)) * 1024


def cases() -> list[tuple[str, str, str]]:
    """(name, method, spec JSON), each about 1 MiB compact (or padded to 4 MiB)."""
    zeros = "[" + ",".join(["0"] * (MIB // 2 - 100)) + "]"
    pairs = "[" + ",".join(["[0,0]"] * (MIB // 6 - 100)) + "]"
    rows = "[" + ",".join(['"0"'] * (MIB // 4 - 100)) + "]"
    small = "[" + ",".join(["[0,0]"] * 600) + "]"
    run = '{"task":"waypoints","seed":0,"overrides":{"waypoints":%s}}'
    return [
        ("batch: waypoints, a list of zeros", "batch", '{"runs":[' + run % zeros + "]}"),
        ("batch: waypoints, a list of pairs", "batch", '{"runs":[' + run % pairs + "]}"),
        ("batch: maze map, a list of strings", "batch",
         '{"runs":[{"task":"maze","seed":0,"overrides":{"map":' + rows + "}}]}"),
        ("batch: grid, 1,000 seeds x 3.6 KB override", "batch",
         '{"grid":{"tasks":["waypoints"],"seeds":1000,"overrides":[{"waypoints":'
         + small + "}]}}"),
        ("batch: 30k explicit runs", "batch",
         '{"runs":[' + ",".join(['{"task":"free_space","seed":0}'] * 30000) + "]}"),
        ("batch: list of pairs, padded to 4 MiB", "batch",
         '{"runs":[' + run % pairs + "]" + " " * (3 * MIB) + "}"),
        ("library: behaviours, a list of zeros", "library", '{"behaviours":' + zeros + "}"),
        # Not JSON, for comparison: the largest StepEnvironment the default limits accept.
        ("step: 10,000 actions, last transition", "step", "last_only"),
        ("step: 10,000 actions, every transition", "step", "all"),
    ]


def warm_up(client: hrl.Client, method: str) -> str | None:
    """One small request of the same kind; returns the environment made for "step"."""
    try:
        if method == "batch":
            client.submit_batch(
                '{"runs":[{"task":"waypoints","seed":0,"overrides":{"waypoints":[0]}}]}')
        elif method == "library":
            client.train_library('{"behaviours":[0]}')
        else:
            env_id = client.create_environment("free").id
            client.step_environment(env_id, [[0.0] * 8] * 10)
            return env_id
    except hrl.HrlError:
        pass
    return None


def send(client: hrl.Client, method: str, spec: str, env_id: str | None) -> tuple[int, str]:
    """Sends the measured request; returns its size in bytes and what came back."""
    if method == "step":
        actions = [[0.1] * 8] * 10_000
        request = hrl.v1.environment_pb2.StepEnvironmentRequest(
            id=env_id, actions=[hrl.v1.environment_pb2.Action(values=a) for a in actions],
            last_only=spec == "last_only")
        answer = client.step_environment(env_id, actions, last_only=spec == "last_only")
        return request.ByteSize(), f"accepted, answer {answer.ByteSize() / MIB:.2f} MiB"
    try:
        if method == "batch":
            client.submit_batch(spec)
        else:
            client.train_library(spec)
        outcome = "accepted"
    except hrl.HrlError as e:
        outcome = f"{e.code.name}: {str(e)[:60]}"
    return len(spec.encode()), outcome


def measure(server: str, name: str, method: str, spec: str) -> None:
    with tempfile.TemporaryDirectory() as data:
        port = free_port()
        # The server allocates with mimalloc: freed memory goes back to the system at once,
        # and the server imports no library (it runs where there is no assets/libraries), so
        # that memory freed before the baseline cannot hide what the request costs. Runs that
        # need a library stop at that check, after their specs were parsed, expanded and
        # validated.
        env = dict(os.environ, MIMALLOC_PURGE_DELAY="0")
        proc = subprocess.Popen(
            [server, "--listen", f"127.0.0.1:{port}", "--data-dir", data],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=data)
        try:
            client = hrl.Client(f"127.0.0.1:{port}", timeout=120)
            for _ in range(200):
                try:
                    client.list_operations()
                    break
                except Exception:
                    time.sleep(0.1)
            # One small request of the same kind first, so that what any request costs once
            # (the first call's lazy set-up, its connection's buffers) is in the baseline.
            env_id = warm_up(client, method)
            # The start-up self check runs on after the first answer: wait for a steady RSS.
            base = status(proc.pid, "VmRSS")
            for _ in range(60):
                time.sleep(0.5)
                now = status(proc.pid, "VmRSS")
                if abs(now - base) < 256 * 1024:
                    break
                base = now
            with open(f"/proc/{proc.pid}/clear_refs", "w") as f:
                f.write("5")  # resets VmHWM to the current RSS
            size, outcome = send(client, method, spec, env_id)
            peak = status(proc.pid, "VmHWM")
            rise = max(peak - base, 0)
            print(f"{name:40s} {size / MIB:6.2f} MiB  peak +{rise / MIB:7.1f} MiB  "
                  f"{rise / size:5.1f}x  ({outcome})", flush=True)
        finally:
            proc.terminate()
            proc.wait(timeout=30)


def main() -> None:
    server = sys.argv[1]
    for name, method, spec in cases():
        measure(server, name, method, spec)


if __name__ == "__main__":
    main()
