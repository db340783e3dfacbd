"""The dependency floors in python/pyproject.toml are true: a fresh venv with exactly the lowest
allowed version of every dependency (">=" read as "==") installs the package and imports it,
generated code included. Prints one JSON summary line; exits non-zero on a failure.

Usage: python python/tests/test_floors.py VENV_DIR
"""

import json
import pathlib
import shutil
import subprocess
import sys
import tomllib
import venv

ROOT = pathlib.Path(__file__).resolve().parents[1]


def main() -> None:
    target = pathlib.Path(sys.argv[1])
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    pins = []
    for d in deps:
        name, _, floor = d.partition(">=")
        assert floor, f"{d}: every dependency needs a floor (>=)"
        pins.append(f"{name.strip()}=={floor.strip()}")
    venv.create(target, with_pip=True)
    py = target / "bin" / "python"
    pip = [str(py), "-m", "pip", "install", "-q", "--disable-pip-version-check"]
    subprocess.run(pip + pins, check=True)
    # Built from a copy: setuptools writes build/ and *.egg-info beside the sources.
    source = target.parent / "hrl-source"
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    subprocess.run(pip + ["--no-deps", str(source)], check=True, cwd=target)
    probe = (
        "import json, grpc, google.protobuf, numpy, gymnasium, hrl, hrl.gym, hrl.connection;"
        "from hrl.v1 import agents_pb2_grpc, environment_pb2_grpc, experiments_pb2_grpc;"
        "print(json.dumps({'grpcio': grpc.__version__, 'protobuf': google.protobuf.__version__,"
        " 'numpy': numpy.__version__, 'gymnasium': gymnasium.__version__}))"
    )
    out = subprocess.run([str(py), "-c", probe], check=True, capture_output=True, text=True,
                         cwd=target)
    print(json.dumps({"pins": pins, "imported": json.loads(out.stdout.strip().splitlines()[-1])}))


if __name__ == "__main__":
    main()
