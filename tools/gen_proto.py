"""Generate Python code for proto/firebim/v1 into the package (firebim.v1), and lint the contracts.

Usage: python tools/gen_proto.py [--lint]

Generation writes services/v1/*_pb2.py (the `firebim` package's source is services/, so this is
`firebim.v1.stages_pb2`); setup.py runs it when the package is built or installed, and the
generated code is never committed. The lint reads the descriptors *with source
info* from protoc and checks the rules of DESIGN §4: package = directory,
every message, field, enum and enum value documented, enums start with
`<ENUM>_UNSPECIFIED = 0`.
"""
from __future__ import annotations

import argparse
import pathlib
import re
import shutil
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parent.parent
PROTO_ROOT = ROOT / "proto"
GEN = ROOT / "services" / "v1"   # = firebim.v1


def proto_files() -> list[pathlib.Path]:
    return sorted((PROTO_ROOT / "firebim" / "v1").glob("*.proto"))


def _protoc(args: list[str]) -> None:
    from grpc_tools import protoc
    import grpc_tools

    include = str(pathlib.Path(grpc_tools.__file__).parent / "_proto")
    rc = protoc.main(["protoc", f"-I{PROTO_ROOT}", f"-I{include}", *args])
    if rc != 0:
        raise SystemExit(f"protoc failed ({rc}) on {args[-1]}")


def generate() -> None:
    files = [str(p) for p in proto_files()]
    with tempfile.TemporaryDirectory() as tmp:
        _protoc([f"--python_out={tmp}", f"--pyi_out={tmp}", *files])
        out = pathlib.Path(tmp) / "firebim" / "v1"
        GEN.mkdir(parents=True, exist_ok=True)
        for old in GEN.glob("*_pb2.py*"):
            old.unlink()
        for f in sorted(out.iterdir()):
            shutil.copy2(f, GEN / f.name)
    (GEN / "__init__.py").write_text('"""Generated from proto/firebim/v1 by tools/gen_proto.py; not committed."""\n')
    print(f"proto: generated {len(files)} files into {GEN.relative_to(ROOT)}")


def lint() -> list[str]:
    """Return a list of lint problems (empty when clean)."""
    from google.protobuf import descriptor_pb2

    problems: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        out = pathlib.Path(tmp) / "set.pb"
        _protoc(["--include_source_info", f"--descriptor_set_out={out}",
                 *[str(p) for p in proto_files()]])
        fds = descriptor_pb2.FileDescriptorSet.FromString(out.read_bytes())
    for fd in fds.file:
        directory = str(pathlib.Path(fd.name).parent).replace("/", ".")
        if fd.package != directory:
            problems.append(f"{fd.name}: package {fd.package!r} != directory {directory!r}")
        comments = {tuple(loc.path): loc.leading_comments.strip()
                    for loc in fd.source_code_info.location}

        def need(path: tuple, what: str) -> None:
            if not comments.get(path):
                problems.append(f"{fd.name}: {what} has no comment")

        def check_enum(enum, path: tuple, scope: str) -> None:
            name = f"{scope}{enum.name}"
            need(path, f"enum {name}")
            prefix = re.sub(r"(?<!^)(?=[A-Z])", "_", enum.name).upper()
            first = enum.value[0]
            if first.number != 0 or first.name != f"{prefix}_UNSPECIFIED":
                problems.append(f"{fd.name}: enum {name} must start with {prefix}_UNSPECIFIED = 0")
            for i, v in enumerate(enum.value):
                need(path + (2, i), f"enum value {v.name}")
                if not v.name.startswith(prefix + "_"):
                    problems.append(f"{fd.name}: enum value {v.name} lacks prefix {prefix}_")

        def check_message(msg, path: tuple, scope: str) -> None:
            name = f"{scope}{msg.name}"
            need(path, f"message {name}")
            for i, f in enumerate(msg.field):
                need(path + (2, i), f"field {name}.{f.name}")
            for i, sub in enumerate(msg.nested_type):
                check_message(sub, path + (3, i), name + ".")
            for i, e in enumerate(msg.enum_type):
                check_enum(e, path + (4, i), name + ".")

        for i, msg in enumerate(fd.message_type):
            check_message(msg, (4, i), "")
        for i, enum in enumerate(fd.enum_type):
            check_enum(enum, (5, i), "")
    return problems


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lint", action="store_true", help="lint the protos instead of generating")
    args = ap.parse_args(argv)
    if args.lint:
        problems = lint()
        for p in problems:
            print("proto-lint:", p)
        print(f"proto-lint: {len(problems)} problem(s) in {len(proto_files())} files")
        return 1 if problems else 0
    generate()
    return 0


if __name__ == "__main__":
    sys.exit(main())
