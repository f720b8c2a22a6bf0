"""`apricot export`: a student checkpoint as ONNX (history in, actions out)."""

from __future__ import annotations

from apricot.cli.args import input_file, output_path, refuse_inputs_as_outputs
from apricot.tools.onnx_export import export_onnx


def run(args) -> None:
  refuse_inputs_as_outputs({"--onnx": args.onnx}, {"--checkpoint": args.checkpoint})
  dims = export_onnx(args.checkpoint, args.onnx)
  print(f"wrote {args.onnx}: history ({dims['history']} × {dims['frame']} floats) → {dims['actions']} actions")


def register(sub) -> None:
  p = sub.add_parser("export", help="write a student checkpoint as ONNX (history in, actions out)")
  p.add_argument("--checkpoint", type=input_file("checkpoint"), required=True, help="a student checkpoint (apricot train --stage student)")
  p.add_argument("--onnx", type=output_path, required=True, help="the .onnx file to write")
  p.set_defaults(run=run)
