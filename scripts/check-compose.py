"""Checks deploy/compose.yaml against what the image and the server accept.

Usage: python scripts/check-compose.py deploy/compose.yaml [HRL_SERVER_BINARY]

Parses the file and checks: the service mounts a volume at /data (the image's VOLUME), every
HRL__* variable names a key of the server's configuration (from `hrl-server --print-config`),
the token and TLS files it names are mounted (a secret, a read-only bind), the health check
runs the image's CLI, and the stop grace period is longer than the server's shutdown grace.
Exits non-zero with what is wrong.
"""

import json
import re
import subprocess
import sys

import yaml


def seconds(v: str) -> float:
    m = re.fullmatch(r"(\d+(?:\.\d+)?)(ms|s|m)?", str(v))
    if not m:
        raise ValueError(f"not a duration: {v!r}")
    return float(m.group(1)) * {"ms": 0.001, "s": 1, "m": 60, None: 1}[m.group(2)]


def main() -> None:
    path = sys.argv[1]
    server = sys.argv[2] if len(sys.argv) > 2 else "dist/hrl-server"
    doc = yaml.safe_load(open(path))
    config = json.loads(subprocess.run([server, "--print-config"], check=True,
                                       capture_output=True, text=True).stdout)
    errors = []
    svc = doc["services"]["hrl-server"]
    volumes = svc.get("volumes", [])
    if not any(str(v).split(":")[1:2] == ["/data"] for v in volumes):
        errors.append("no volume mounted at /data")
    env = svc.get("environment", {})
    for key in env:
        if not key.startswith("HRL__"):
            continue
        node = config
        for part in key[len("HRL__"):].lower().split("__"):
            if not isinstance(node, dict) or part not in node:
                errors.append(f"{key}: no such configuration key")
                break
            node = node[part]
    mounts = [str(v).split(":")[1] for v in volumes if ":" in str(v)]
    mounted = lambda f: any(f == m or f.startswith(m.rstrip("/") + "/") for m in mounts)
    for secret in svc.get("secrets", []):
        name = secret if isinstance(secret, str) else secret["source"]
        if "file" not in doc.get("secrets", {}).get(name, {}):
            errors.append(f"secret {name} has no file")
        mounts.append(f"/run/secrets/{name}")
    for key in ("HRL__AUTH__TOKEN_FILE", "HRL__TLS__CERT_FILE", "HRL__TLS__KEY_FILE"):
        if key in env and not mounted(env[key]):
            errors.append(f"{key}={env[key]} is not inside a mounted volume or secret")
    test = svc.get("healthcheck", {}).get("test", [])
    if test[:2] != ["CMD", "/opt/hrl/hrl"] or "health" not in test:
        errors.append(f"the health check does not run the image's CLI: {test}")
    for flag in ("--ca-file",):
        if flag in test and not mounted(test[test.index(flag) + 1]):
            errors.append(f"health check {flag} is not mounted")
    grace = float(env.get("HRL__SERVER__SHUTDOWN_GRACE_SECS", config["server"]["shutdown_grace_secs"]))
    if seconds(svc.get("stop_grace_period", "10s")) <= grace + 1:
        errors.append(f"stop_grace_period must exceed the server's grace ({grace} s) by more than 1 s")
    if errors:
        sys.exit("compose check failed:\n  " + "\n  ".join(errors))
    print(f"image-test: {path}: {len(env)} settings, volume, secret, TLS mounts, health check and "
          "stop grace check out")


if __name__ == "__main__":
    main()
