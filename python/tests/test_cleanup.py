"""RemoteAnt cleans up after itself: garbage collection deletes its server environment; and a
client killed with SIGKILL (which runs no finalizer) leaves one behind, for the server's
``limits.environment_idle_secs`` to delete. Prints the ids as one JSON line, then kills itself.

Usage: python python/tests/test_cleanup.py HOST:PORT
"""

import gc
import json
import os
import signal
import sys

import numpy as np

from hrl.gym import RemoteAnt


def main() -> None:
    address = sys.argv[1]
    collected = RemoteAnt(address=address)
    collected.reset(seed=0)
    collected_id = collected.id
    del collected
    gc.collect()
    left = RemoteAnt(address=address)
    left.reset(seed=0)
    left.step(np.zeros(8))
    print(json.dumps({"collected": collected_id, "left": left.id}), flush=True)
    os.kill(os.getpid(), signal.SIGKILL)


if __name__ == "__main__":
    main()
