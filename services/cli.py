"""The `firebim` command. Every subcommand has --help.

Stack commands run a local stack (a Zenoh router and every service as
processes on 127.0.0.1); stage commands run one stage's pure function on files.
"""
from __future__ import annotations

import argparse
import sys


def _add_serve(sub) -> None:
    p = sub.add_parser("serve", help="run one service process (router, coordinator or a stage worker)",
                       description="Run one service: 'router', 'coordinator', or a stage "
                                   "(ingest, split, segment, merge, reconstruct, project, cluster, bim-writer).")
    p.add_argument("stage", help="service to run")
    p.add_argument("--config", help="YAML config file (unknown keys are errors)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one config key, e.g. --set bus.connect='[\"tcp/10.0.0.2:7447\"]'")
    p.add_argument("--validate-config", action="store_true", help="check the config and exit")
    p.add_argument("--handler", help=argparse.SUPPRESS)
    p.set_defaults(func=lambda a: __import__("firebim.serve", fromlist=["main"]).main(
        a.stage, a.config, a.set, a.validate_config, a.handler))


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="firebim", description=__doc__.splitlines()[0] if __doc__ else "")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    _add_serve(sub)
    from firebim import commands
    commands.register(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "func", None):
        ap.print_help()
        return 2
    try:
        rc = args.func(args)
    except OSError as exc:  # a path given on the command line cannot be read or written: one line, not a traceback
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"firebim {args.command}: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except Exception as exc:
        if type(exc).__module__.split(".")[0] != "ifcopenshell":
            raise  # a bug: the traceback is wanted
        print(f"firebim {args.command}: the IFC model could not be processed ({exc})", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"firebim {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
