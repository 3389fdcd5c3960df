"""Video of one of the paper's cases, written through ``gymnasium.wrappers.RecordVideo``.

``flexarm-video --case 4`` runs the paper's PD on case 4 with the residual monitor and
writes ``results/case_studies/case4.mp4`` next to the case-study figures: the arm with its
deflected forearm (magnified 3x), the reference as a grey ghost, faulty motors in red and
contacts as green arrows, one frame per 20 ms in simulated time (50 fps). The PD runs every
2 ms inside :class:`flexarm_gym.agents.PDResidualAction` with a zero correction, which is
the PD alone; the video takes one frame per policy step, so ``render_fps`` is 50 and a 30 s
case gives 1,500 frames plus the reset's. Beside it, ``case4.manifest.json``
(:mod:`flexarm_gym.agents.experiments.outputs`) says ``"finished": true`` once the video is in
place. ``--every-step`` records the base env instead (500 fps, 10x the frames and the memory:
RecordVideo keeps every frame until the episode ends, 0.5 MB each). Needs the ``video``
extra. Also ``python -m flexarm_gym.scripts.record_video``.
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np

import flexarm_gym  # noqa: F401  (registers Flexarm-v0)
from flexarm_gym.agents import PDController, PDResidualAction, run_episode
from flexarm_gym.agents.experiments import cli as _cli
from flexarm_gym.agents.experiments.outputs import OutputRun
from flexarm_gym.wrappers import ResidualMonitor


class ZeroCorrection:
    """The policy of PDResidualAction that adds nothing to the PD: the PD alone."""

    def predict(self, observation: np.ndarray, *args: Any, **kwargs: Any) -> tuple[Any, None]:
        """A zero correction."""
        return np.zeros(2, dtype=np.float32), None


def main(argv: list[str] | None = None) -> dict:
    """Write the video and return a summary (path, frames, fps, detection time)."""
    parser = _cli.parser(__doc__)
    parser.add_argument("--case", type=int, default=1, choices=(1, 2, 3, 4))
    _cli.add_duration(parser)
    _cli.add_out(parser, "results/case_studies")
    parser.add_argument(
        "--every-step", action="store_true", help="a frame every 2 ms env step (500 fps)"
    )
    args = parser.parse_args(argv)
    from gymnasium.wrappers import RecordVideo

    name = f"case{args.case}"
    # The folder is shared with the case studies: this video has a manifest of its own.
    outputs = OutputRun(
        args.out, "flexarm-video", args, seeds={"reset": 0}, results=[f"{name}.mp4"],
        manifest=f"{name}.manifest.json",
    ).start()  # fmt: skip
    # RecordVideo creates its folder (and warns when it exists already).
    out = outputs.stage / "video"
    env = gym.make(
        "Flexarm-v0",
        scenario=f"paper_case_{args.case}",
        duration=args.duration,
        render_mode="rgb_array",
    )
    env = ResidualMonitor(env)
    if not args.every_step:
        env = PDResidualAction(env)
    # With PDResidualAction the action is the correction on top of the PD: zero.
    policy = PDController(env) if args.every_step else ZeroCorrection()
    env = RecordVideo(
        env,
        str(out),
        episode_trigger=lambda episode: episode == 0,
        name_prefix=name,
        disable_logger=True,
    )
    fps = env.metadata["render_fps"]
    start = time.perf_counter()
    episode = run_episode(env, policy, seed=0)
    env.close()  # writes the video
    steps, info = episode.steps, episode.info
    (out / f"{name}-episode-0.mp4").replace(outputs.stage / f"{name}.mp4")
    out.rmdir()
    path = outputs.out / f"{name}.mp4"
    summary = {
        "path": str(path),
        "fps": fps,
        "steps": steps,
        "frames_captured": steps + 1,
        "first_detection_time": info["first_detection_time"],
        "wall_time_s": round(time.perf_counter() - start, 1),
    }
    outputs.finish(record=summary)
    print(
        f"paper case {args.case}: {path} ({steps + 1} frames at {fps:g} fps, "
        f"{args.duration:g} s simulated; first detection at {info['first_detection_time']} s), "
        f"{summary['wall_time_s']} s wall time"
    )
    return summary


cli = _cli.console_script(main)


if __name__ == "__main__":
    raise SystemExit(cli())
