"""`apricot play`: chosen worlds of a rollout (one policy or a chain) to a USD stage (--usd), a
GIF or MP4 (--video), or one world live in MuJoCo's viewer (--viewer)."""

from __future__ import annotations

import numpy as np

from apricot.cli.args import (add_device, input_file, output_path, positive_float, positive_int,
                              refuse_inputs_as_outputs, seed)
from apricot.cli.evaluate import SHIPPED, chain_paths, check_bank, policies_from_args
from apricot.errors import ApricotError
from apricot.eval.starts import eval_setup
from apricot.sim.shapes import ALL_SHAPES
from apricot.tools import video, viewer
from apricot.tools.usd import USD_SUFFIXES, play


def parse_worlds(text: str) -> list[int]:
  try:
    worlds = [int(t) for t in text.split(",")]
  except ValueError:
    raise ApricotError(f"--worlds needs comma-separated world indices, got {text!r}") from None
  if any(w < 0 for w in worlds) or len(set(worlds)) != len(worlds):
    raise ApricotError(f"--worlds needs distinct non-negative indices, got {text!r}")
  return worlds


def check_outputs(args) -> None:
  """One output per call, each checked (suffix, size, what writing it needs) before any work."""
  chosen = [o for o, v in (("--usd", args.usd), ("--video", args.video), ("--viewer", args.viewer)) if v]
  if len(chosen) != 1:
    both = f", not {' and '.join(chosen)}" if chosen else ""
    raise ApricotError(f"give one of --usd FILE, --video FILE or --viewer{both}")
  if not args.video and (args.size is not None or args.fps is not None):
    raise ApricotError("--size and --fps go with --video")
  if args.camera is not None and args.usd:
    raise ApricotError("--camera goes with --video or --viewer")
  if args.usd and args.usd.suffix not in USD_SUFFIXES:
    raise ApricotError(f"--usd must end in {', '.join(USD_SUFFIXES)}, got {args.usd.name}")
  if args.video:
    args.size = video.parse_size(args.size) if args.size is not None else video.DEFAULT_SIZE
    video.check_video_path(args.video, args.size)
  args.camera = video.parse_camera(args.camera)


def run(args) -> None:
  refuse_inputs_as_outputs({"--usd": args.usd, "--video": args.video},
                           {"--chain/--checkpoint": chain_paths(args), "--bank": args.bank})
  check_outputs(args)
  worlds = parse_worlds(args.worlds)
  if args.viewer and len(worlds) != 1:
    raise ApricotError(f"--viewer shows one world: give --worlds W (one index), got {args.worlds!r}")
  if args.num_envs is None:
    args.num_envs = max(worlds) + 1
  if max(worlds) >= args.num_envs:
    raise ApricotError(f"--worlds {args.worlds} needs at least {max(worlds) + 1} worlds, --num-envs is {args.num_envs}")
  if args.video:
    video.gl_backend()  # names what to install before the rollout
  if args.viewer:
    viewer.check_display()
  policies = policies_from_args(args, shipped_default=True)
  check_bank(args.bank)
  bank, source = eval_setup(args, policies)
  if max(worlds) >= len(bank):
    raise ApricotError(f"only {len(bank)} initial states are available; --worlds must be below {len(bank)}")
  names = ' → '.join(p.task for p in policies)
  if args.viewer:
    print(f"apricot play: {names} in world {worlds[0]} live (space: pause/resume, right arrow: one step while "
          "paused, backspace or R: restart) ...", flush=True)
    live = viewer.view(policies, bank.select(np.array(worlds)), args.device, args.seed, worlds[0], args.steps,
                       args.camera)
    print(f"world {worlds[0]} ({live.shape}): {live.steps} steps" + (f", {live.result}" if live.result else ""))
    return
  print(f"apricot play: {names} in {len(bank)} worlds, recording {worlds} ...", flush=True)
  if args.video:
    rec, run, frames, fps = video.play_video(policies, bank, worlds, args.video, args.device, args.seed, args.steps,
                                             args.size, args.fps, args.camera)
  else:
    rec, run = play(policies, bank, worlds, args.usd, args.device, args.seed, args.steps, source)
    frames, fps = len(rec.frames), 1.0 / rec.dt
  steps = len(rec.frames) - 1
  for w in worlds:
    done = [p.task for i, p in enumerate(policies) if run.started[i, w] and run.success[i, w]]
    print(f"world {w} ({ALL_SHAPES[bank.shape_id[w]].name}): {len(done)}/{len(policies)} primitives succeeded"
          + (f" ({', '.join(done)})" if done else ""))
  if args.steps is not None and steps >= args.steps:
    print(f"recording stopped after --steps {args.steps}")
  print(f"wrote {args.usd or args.video}: {len(worlds)} worlds, {frames} frames at {fps:g} fps")


def register(sub) -> None:
  p = sub.add_parser("play", help="record a rollout (one policy or a chain) of chosen worlds to USD or video, "
                                  "or play one world live")
  p.add_argument("--checkpoint", default=None, help="one policy checkpoint (neither this nor --chain: the shipped "
                                                    "students, as many primitives as ship)")
  p.add_argument("--chain", nargs="?", const=SHIPPED, default=None,
                 help="comma-separated checkpoints played in sequence; alone: the shipped students A → B → C → D")
  p.add_argument("--usd", type=output_path, default=None, help="the stage to write (.usd, .usda or .usdc)")
  p.add_argument("--video", type=output_path, default=None,
                 help="the video to write (.gif, or .mp4 with the video extra), the worlds tiled in each frame")
  p.add_argument("--viewer", action="store_true", help="play one world live in MuJoCo's viewer")
  p.add_argument("--worlds", default="0", help="comma-separated world indices to record (default 0; --viewer: one)")
  p.add_argument("--steps", type=positive_int, default=None, help="record at most this many control steps")
  p.add_argument("--size", default=None,
                 help=f"--video: pixels per world tile, WIDTHxHEIGHT (default {video.DEFAULT_SIZE[0]}x"
                      f"{video.DEFAULT_SIZE[1]})")
  p.add_argument("--fps", type=positive_float, default=None,
                 help="--video: frames per second (default: real time, the control rate)")
  p.add_argument("--camera", default=None,
                 help="a camera of the scene, or AZIMUTH,ELEVATION[,DISTANCE] (deg, deg, m) of a free camera around "
                      f"the held object (default {','.join(f'{v:g}' for v in video.DEFAULT_VIEW)})")
  p.add_argument("--num-envs", type=positive_int, default=None, help="worlds simulated (default: largest index + 1)")
  p.add_argument("--shapes", default="train", help="shape set of the generated initial states: train or grid")
  p.add_argument("--bank", type=input_file("bank file"), default=None, help="initial states of the first policy (.npz)")
  p.add_argument("--seed", type=seed, default=0)
  add_device(p)
  p.set_defaults(run=run)
