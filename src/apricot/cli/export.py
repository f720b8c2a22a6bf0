"""`apricot export`: a student checkpoint as ONNX (history in, actions out), or any policy
checkpoint cut to its inference weights (`--policy`, what policies/ ships)."""

from __future__ import annotations

from apricot.cli.args import input_file, output_path, refuse_inputs_as_outputs
from apricot.errors import ApricotError
from apricot.rl.checkpoint import inference_weights, load_checkpoint, save_checkpoint
from apricot.rl.shipped import PRIMITIVES, shipped_policy
from apricot.tools.onnx_export import export_onnx


def run(args) -> None:
  if (args.onnx is None) == (args.policy is None):
    raise ApricotError("give one of --onnx OUT.onnx (a student as ONNX) or --policy OUT.pt (inference weights)")
  out = args.onnx or args.policy
  if args.checkpoint is None:
    if args.policy is not None:
      raise ApricotError("--policy cuts a training checkpoint: give --checkpoint CKPT (the shipped policies are cut "
                         "already)")
    task = args.task or PRIMITIVES[0]
    args.checkpoint = shipped_policy(task, "student").path
    print(f"the shipped student of {task}: {args.checkpoint}", flush=True)
  elif args.task is not None:
    raise ApricotError("--task picks a shipped student; with --checkpoint the checkpoint names its task")
  refuse_inputs_as_outputs({"--onnx/--policy": out}, {"--checkpoint": args.checkpoint})
  if args.policy is not None:
    ckpt = load_checkpoint(args.checkpoint)
    save_checkpoint(args.policy, inference_weights(ckpt))
    print(f"wrote {args.policy}: the {ckpt['stage']} of {ckpt['task']} at iteration {ckpt['iteration']}, "
          f"inference weights only ({args.policy.stat().st_size / 1e6:.2f} MB)")
    return
  dims = export_onnx(args.checkpoint, args.onnx)
  print(f"wrote {args.onnx}: history ({dims['history']} × {dims['frame']} floats) → {dims['actions']} actions")


def register(sub) -> None:
  p = sub.add_parser("export", help="write a student as ONNX, or a policy's inference weights")
  p.add_argument("--checkpoint", type=input_file("checkpoint"), default=None,
                 help="a policy checkpoint (a student for --onnx); without it --onnx exports a shipped student")
  p.add_argument("--task", choices=PRIMITIVES, default=None,
                 help="without --checkpoint: the primitive whose shipped student --onnx exports (default primitive_a)")
  p.add_argument("--onnx", type=output_path, default=None, help="the .onnx file to write (a student)")
  p.add_argument("--policy", type=output_path, default=None,
                 help="the .pt file to write: the checkpoint without critic, optimiser, RNG or curriculum")
  p.set_defaults(run=run)
