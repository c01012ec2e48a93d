"""Compile schemas/*.proto into the shipped FileDescriptorSet ``schemas/ttpipe.fds``.

Run from the repository root after editing a ``.proto`` file::

    .venv/bin/python schemas/build.py          # rewrite schemas/ttpipe.fds
    .venv/bin/python schemas/build.py --check  # exit 1 if the shipped file is stale

Needs grpcio-tools (a dev dependency); the pipeline itself never runs protoc.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
PROTOS = ("ttpipe.proto",)
OUTPUT = HERE / "ttpipe.fds"


def compile_descriptor_set(directory: Path = HERE) -> bytes:
    """Serialized FileDescriptorSet of :data:`PROTOS`, compiled by grpcio-tools' protoc."""
    from grpc_tools import protoc

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out.fds"
        rc = protoc.main(
            ["protoc", f"--proto_path={directory}", f"--descriptor_set_out={out}", *PROTOS]
        )
        if rc != 0:
            raise RuntimeError(f"protoc failed with exit code {rc}")
        return out.read_bytes()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only check the shipped file")
    args = parser.parse_args(argv)
    data = compile_descriptor_set()
    if args.check:
        ok = OUTPUT.is_file() and OUTPUT.read_bytes() == data
        print(f"{OUTPUT}: {'up to date' if ok else 'STALE, run schemas/build.py'}")
        return 0 if ok else 1
    OUTPUT.write_bytes(data)
    print(f"wrote {OUTPUT} ({len(data)} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
