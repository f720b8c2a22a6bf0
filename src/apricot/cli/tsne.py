"""`apricot tsne`: t-SNE of a policy's latent over the training shapes, as a PNG."""

from __future__ import annotations

from apricot.cli.args import (add_device, input_file, output_path, positive_float, positive_int, refuse_inputs_as_outputs,
                              seed)
from apricot.tools.commands import tsne_png


def run(args) -> None:
  refuse_inputs_as_outputs({"--out": args.out}, {"--checkpoint": args.checkpoint, "--bank": args.bank})
  tsne_png(args.checkpoint, args.bank, args.out, args.num_envs, args.iterations, args.perplexity, args.device,
           args.seed, log=lambda s: print(s, flush=True))


def register(sub) -> None:
  p = sub.add_parser("tsne", help="t-SNE of the policy's latent for the training shapes → PNG")
  p.add_argument("--checkpoint", type=input_file("checkpoint"), required=True, help="a teacher (z = μ(h)) or student (ẑ = φ(o)) checkpoint")
  p.add_argument("--out", type=output_path, required=True, help="the .png to write")
  p.add_argument("--iterations", type=positive_int, default=100, help="control steps collected (default 100)")
  p.add_argument("--num-envs", type=positive_int, default=36,
                 help="worlds, spread evenly over the 9 training shapes (default 36)")
  p.add_argument("--bank", type=input_file("bank file"), default=None, help="initial states (.npz); needed for tasks that start from another's")
  p.add_argument("--perplexity", type=positive_float, default=30.0, help="t-SNE perplexity (capped for few samples)")
  p.add_argument("--seed", type=seed, default=0)
  add_device(p)
  p.set_defaults(run=run)
