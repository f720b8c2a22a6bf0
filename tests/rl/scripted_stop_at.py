"""Run by test_distributed.py under torchrun (two ranks, gloo): a teacher run whose same-start
evaluations are scripted (a 4-world run succeeds nowhere), rank 0's reaching --stop-at after
iteration 1. Only rank 0 may evaluate; every rank has to stop after that iteration."""

import os
import sys

import apricot.rl.train as train_module
from apricot.rl.run import RunConfig

FIGURES = [0.2, 0.6, 0.9, 0.9, 0.9]


def scripted(cfg, bank, policy, handover=None):
  assert os.environ["RANK"] == "0", "only rank 0 evaluates"
  success = FIGURES.pop(0)  # primitive_a hands on: every successful end holds
  return {"success": success, "stage": 1.0, "return": 0.0, "held": 1.0, "tested": 4.0, "handed_over": success}


if __name__ == "__main__":
  train_module.same_start_eval = scripted
  bank, log_dir = sys.argv[1:3]
  train_module.train(RunConfig(task="primitive_a", num_envs=4, device="cpu", max_iterations=5, log_dir=log_dir,
                               bank=bank, eval_interval=1, eval_from=0.0, eval_envs=4, stop_at=0.6),
                     log=lambda s: print(s, flush=True))
