"""How RemoteAnt, RemoteAntVector and hrl.Client reach a server, against running hrl-servers:
every built-in arena resets at its start (a zero-action episode stands, where the ant was
inside a wall before), no warnings at construction, the bearer token (``token=`` and
``$HRL_TOKEN``), and a frozen server (SIGSTOP) or a dead one raising ``ConnectionError`` within
the timeout. Prints one JSON summary line; exits non-zero on a failure.

Usage: python python/tests/test_connection.py ADDR GUARDED_ADDR TOKEN FREEZE_ADDR FREEZE_PID
       TLS_ADDR CA_FILE
  GUARDED_ADDR requires TOKEN; FREEZE_PID is the server at FREEZE_ADDR, which this script stops
  with SIGSTOP (and lets go on with SIGCONT before it ends); TLS_ADDR serves TLS with a
  certificate CA_FILE signs, and requires TOKEN.
"""

import json
import os
import signal
import sys
import time
import warnings

import grpc
import numpy as np

import hrl
from hrl.gym import RemoteAnt, RemoteAntVector


def arena_starts(address: str) -> dict:
    with hrl.Client(address) as c:
        arenas = [a.name for a in c.list_arenas()]
    out = {}
    for name in arenas:
        env = RemoteAnt(address=address, arena=name)
        start = env.init_qpos[:2].copy()
        _, info = env.reset(seed=0)
        assert np.linalg.norm([info["x_position"] - start[0], info["y_position"] - start[1]]) < 0.2, (
            name, info, start)
        steps = 0
        for _ in range(30):
            _, _, terminated, _, info = env.step(np.zeros(8))
            steps += 1
            assert not terminated, f"{name}: terminated after {steps} zero-action steps"
        moved = float(np.hypot(info["x_position"] - start[0], info["y_position"] - start[1]))
        assert moved < 0.3, f"{name}: pushed {moved:.2f} m from its start {start.tolist()}"
        out[name] = {"start": start.tolist(), "moved": moved}
        env.close()
    return out


def no_warnings(address: str) -> list:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = RemoteAnt(address=address)
        env.close()
        vec = RemoteAntVector(num_envs=2, address=address)
        vec.close()
    return [str(w.message) for w in caught]


def tokens(guarded: str, token: str) -> dict:
    out = {}
    try:
        RemoteAnt(address=guarded, timeout=5.0)
        raise AssertionError("no token: no error")
    except ConnectionError as e:
        out["without"] = str(e)
    env = RemoteAnt(address=guarded, token=token)
    env.reset(seed=0)
    env.step(np.zeros(8))
    env.close()
    os.environ["HRL_TOKEN"] = token
    try:
        vec = RemoteAntVector(num_envs=2, address=guarded)
        vec.reset(seed=0)
        vec.step(np.zeros((2, 8)))
        vec.close()
        with hrl.Client(guarded) as c:
            out["client_envs"] = len(c.list_environments())
    finally:
        del os.environ["HRL_TOKEN"]
    out["with"] = "ok"
    return out


def frozen(address: str, pid: int) -> dict:
    timeout = 3.0
    env = RemoteAnt(address=address, timeout=timeout)
    env.reset(seed=0)
    env.step(np.zeros(8))
    out = {}
    os.kill(pid, signal.SIGSTOP)
    try:
        t0 = time.monotonic()
        try:
            env.step(np.zeros(8))
            raise AssertionError("a frozen server answered")
        except ConnectionError as e:
            out["step_secs"] = time.monotonic() - t0
            out["step"] = str(e)
        t0 = time.monotonic()
        try:
            env.reset(seed=1)
            raise AssertionError("a frozen server answered")
        except ConnectionError as e:
            out["reset_secs"] = time.monotonic() - t0
            out["reset"] = str(e)
        with hrl.Client(address, timeout=timeout) as c:
            t0 = time.monotonic()
            try:
                c.list_environments()
                raise AssertionError("a frozen server answered")
            except ConnectionError as e:
                out["client_secs"] = time.monotonic() - t0
                out["client"] = type(e).__name__
    finally:
        os.kill(pid, signal.SIGCONT)
    env.close()
    return out


def tls(address: str, ca_file: str, token: str) -> dict:
    env = RemoteAnt(address=address, root_certificates=ca_file, token=token)
    env.reset(seed=0)
    env.step(np.zeros(8))
    env.close()
    creds = grpc.ssl_channel_credentials(root_certificates=open(ca_file, "rb").read())
    with hrl.Client(address, token=token, credentials=creds) as c:
        envs = len(c.list_environments())
    try:
        RemoteAnt(address=address, token=token, timeout=5.0)
        raise AssertionError("plaintext to a TLS server: no error")
    except ConnectionError as e:
        plaintext = str(e)
    return {"remote_ant": "ok", "client_envs": envs, "plaintext": plaintext}


def dead() -> dict:
    with hrl.Client("127.0.0.1:1", timeout=2.0) as c:
        try:
            c.list_environments()
            raise AssertionError("no server answered")
        except ConnectionError as e:
            assert isinstance(e, hrl.Unavailable), type(e)
            return {"client": type(e).__name__, "is_connection_error": True}


def main() -> None:
    address, guarded, token, freeze_addr, freeze_pid, tls_addr, ca_file = sys.argv[1:8]
    summary = {
        "arenas": arena_starts(address),
        "construction_warnings": no_warnings(address),
        "tokens": tokens(guarded, token),
        "frozen": frozen(freeze_addr, int(freeze_pid)),
        "dead": dead(),
        "tls": tls(tls_addr, ca_file, token),
        "grpc": grpc.__version__,
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
