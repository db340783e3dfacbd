"""Leases (against a server with limits.environment_idle_secs 2 and max_environments 4): a
call on one environment of a lease keeps its others alive while an environment of another
lease goes; RenewLease and ReleaseLease; the limit's message names the leases; RemoteAnt's
default lease is the process's own. Prints one JSON summary line.

Usage: python python/tests/test_lease.py HOST:PORT
"""

import json
import sys
import time

import numpy as np

import hrl
from hrl.connection import default_lease
from hrl.gym import RemoteAnt


def main(address: str) -> None:
    out = {}
    a = RemoteAnt(address=address, lease="test-lease")
    b = RemoteAnt(address=address, lease="test-lease")
    c = RemoteAnt(address=address, lease="other-lease")
    mine = RemoteAnt(address=address)
    for env in (a, b, c, mine):
        env.reset(seed=0)
    with hrl.Client(address) as client:
        listed = {e.id: e.lease for e in client.list_environments()}
        out["default_lease_is_the_process's"] = listed[mine.id] == default_lease()
        try:
            client.create_environment("free")
            out["limit"] = None
        except hrl.ResourceExhausted as e:
            out["limit"] = str(e)
        # Only a is called, for twice the idle time: b is kept by the lease, c and mine go.
        start = time.monotonic()
        while time.monotonic() - start < 5.0:
            a.step(np.zeros(8))
            time.sleep(0.2)
        alive = {e.id for e in client.list_environments()}
        out["a"], out["b"] = a.id in alive, b.id in alive
        out["c"], out["mine"] = c.id in alive, mine.id in alive
        out["renewed"] = sorted(client.renew_lease("test-lease").environment_ids) == sorted(
            [a.id, b.id])
        out["listed_by_lease"] = sorted(
            e.id for e in client.list_environments(lease="test-lease")) == sorted([a.id, b.id])
        released = client.release_lease("test-lease")
        out["released"] = sorted(released.environment_ids) == sorted([a.id, b.id])
        out["idle_secs"] = released.idle_secs
        out["left_after_release"] = len(client.list_environments(lease="test-lease"))
        for key, lease in (("renew_unknown", "no-such-lease"), ("renew_bad", "a b")):
            try:
                client.renew_lease(lease)
                out[key] = None
            except hrl.HrlError as e:
                out[key] = type(e).__name__ + ": " + str(e)
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "127.0.0.1:50051")
