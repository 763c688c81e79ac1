"""The ``toolkit`` command line: thin verbs over the Python API."""

from __future__ import annotations

import argparse
import json
import sys


def _robots(args) -> int:
    from .robot import CATALOG, Robot

    rows = []
    for name, entry in CATALOG.items():
        try:
            robot = Robot.load(name)
        except (FileNotFoundError, ValueError) as err:  # e.g. example-robot-data missing
            rows.append({"name": name, "error": str(err)})
            continue
        rows.append({"name": name, "dof": robot.nq, "ee_frame": robot.ee_frame, "joints": robot.joint_names,
                     "description": entry.description})
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for row in rows:
        if "error" in row:
            print(f"{row['name']:<10} unavailable: {row['error']}")
            continue
        print(f"{row['name']:<10} {row['dof']} dof  ee={row['ee_frame']:<24} {row['description']}")
        print(f"{'':<10} joints: {', '.join(row['joints'])}")
    return 0


def _robot(args) -> int:
    from .robot import Robot

    locked = dict(_key_value(s) for s in args.lock)
    robot = Robot.load(args.name, ee_frame=args.ee_frame, locked=locked or None)
    print(robot.summary())
    return 0


def _key_value(text: str) -> tuple[str, float]:
    key, sep, value = text.partition("=")
    if not sep:
        raise SystemExit(f"error: expected JOINT=VALUE, got {text!r}")
    try:
        return key, float(value)
    except ValueError:
        raise SystemExit(f"error: value of {key!r} is {value!r}, not a number") from None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="toolkit", description="Constrained trajectory planning for redundant robot arms (CasADi, Pinocchio).")
    verbs = parser.add_subparsers(dest="verb", required=True)

    p = verbs.add_parser("robots", help="list the robots that can be loaded by name, with their planned joints")
    p.add_argument("--json", action="store_true", help="print one JSON list")
    p.set_defaults(run=_robots)

    p = verbs.add_parser("robot", help="load one robot (a name or a URDF path) and print its model summary")
    p.add_argument("name", help="a name from `toolkit robots` or a path to a .urdf file")
    p.add_argument("--ee-frame", default=None, help="end-effector frame (default: the robot's)")
    p.add_argument("--lock", action="append", default=[], metavar="JOINT=VALUE",
                   help="lock a non-planned joint at a value, e.g. --lock torso_lift_joint=0.2")
    p.set_defaults(run=_robot)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except (ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
