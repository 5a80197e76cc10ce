"""`python -m sim_node render ...` draws an episode; `python -m sim_node calibrate` writes docs/CALIBRATION.md;
`python -m sim_node spec SCENARIO` prints a scenario's team (the TeamSpec) as JSON, for tools that must not import
the simulator (the robots' team launcher); `python -m sim_node world SCENARIO --out FILE` writes the constants the
robots' observation providers read (stsr_ros.contract.observation.WorldDescription)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from sim_node.calibrate import calibrate, calibration_markdown
from sim_node.core import SkirmishCore, describe_world
from sim_node.errors import SimError
from sim_node.heuristic import HeuristicPolicy, Policy, RandomPolicy

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m sim_node", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    render = commands.add_parser("render", help="play one episode and write it as a GIF (or MP4 with ffmpeg)")
    render.add_argument("--scenario", default="MMM2", help="built-in scenario name or path to a .json file")
    render.add_argument("--out", type=Path, default=Path("episode.gif"), help="output file, .gif or .mp4")
    render.add_argument("--policy", choices=("random", "heuristic"), default="heuristic", help="who plays the allies")
    render.add_argument("--seed", type=int, default=0, help="episode seed")
    render.add_argument("--max-steps", type=int, default=None, help="stop after this many steps")
    render.add_argument("--fps", type=float, default=8.0, help="frames per second of the output")
    spec = commands.add_parser("spec", help="print the scenario's team (TeamSpec) as JSON")
    spec.add_argument("scenario", help="built-in scenario name or path to a .json file")
    world = commands.add_parser("world", help="write the scenario's world description (what robots' providers read)")
    world.add_argument("scenario", help="built-in scenario name or path to a .json file")
    world.add_argument("--out", type=Path, required=True, help="JSON file to write")
    cal = commands.add_parser("calibrate", help="random and heuristic win rates on every scenario -> markdown")
    cal.add_argument("--episodes", type=int, default=200, help="episodes per scenario and policy")
    cal.add_argument("--scenarios", nargs="*", default=None, help="only these scenarios (default: all built in)")
    cal.add_argument("--out", type=Path, default=Path("docs/CALIBRATION.md"), help="markdown file to write")
    cal.add_argument("--seed", type=int, default=0, help="first episode seed")
    return parser


def main(args: Sequence[str] | None = None) -> int:
    options = _parser().parse_args(args)
    try:
        if options.command == "render":
            from sim_node.render import record_episode, write_video  # noqa: PLC0415 - needs pillow / imageio

            core = SkirmishCore(options.scenario, 1)
            policy: Policy = RandomPolicy(options.seed) if options.policy == "random" else HeuristicPolicy(core.layouts)
            frames = record_episode(core, policy, options.seed, options.max_steps)
            out = write_video(frames, options.out, options.fps)
            print(f"wrote {out} ({len(frames)} frames, won={bool(core.won[0])})")
        elif options.command == "spec":
            print(json.dumps(SkirmishCore(options.scenario, 1).spec.to_dict()))
        elif options.command == "world":
            describe_world(SkirmishCore(options.scenario, 1).scenario).write(options.out)
            print(f"wrote {options.out}")
        else:
            results = calibrate(options.scenarios, options.episodes, options.seed)
            command = "python -m sim_node calibrate" + (
                "" if options.episodes == 200 else f" --episodes {options.episodes}"
            )
            if options.scenarios:
                command += " --scenarios " + " ".join(options.scenarios)
            options.out.parent.mkdir(parents=True, exist_ok=True)
            options.out.write_text(calibration_markdown(results, command))
            print(f"wrote {options.out}")
    except SimError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
