"""Regenerate ``echo_hri_pb2.py`` (+ ``.pyi``) from ``echo_hri.proto`` with grpcio-tools.

Kept as a module so the test that guards against stale generated code runs the very same
command as a developer does. grpcio-tools is a development tool only: it is imported lazily.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

log = logging.getLogger("protocol.schemas.generate")

SCHEMA_DIR = Path(__file__).resolve().parent
PROTO_NAME = "echo_hri.proto"


def generate(out_dir: Path = SCHEMA_DIR) -> list[Path]:
    """Run protoc on echo_hri.proto into `out_dir`; return the written files."""
    from grpc_tools import protoc  # dev-only dependency

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    args = [
        "protoc",
        f"--proto_path={SCHEMA_DIR}",
        f"--python_out={out_dir}",
        f"--pyi_out={out_dir}",
        str(SCHEMA_DIR / PROTO_NAME),
    ]
    rc = protoc.main(args)
    if rc != 0:
        raise RuntimeError(f"protoc failed with exit code {rc} on {SCHEMA_DIR / PROTO_NAME}")
    written = [out_dir / "echo_hri_pb2.py", out_dir / "echo_hri_pb2.pyi"]
    log.info("generated %s", ", ".join(str(p) for p in written))
    return written


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=SCHEMA_DIR, help="output folder (default: next to the .proto)")
    ns = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s [%(name)s] %(message)s")
    for path in generate(ns.out):
        print(path)


if __name__ == "__main__":
    main()
