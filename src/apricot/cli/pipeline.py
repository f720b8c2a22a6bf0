"""`apricot pipeline`: banks, teachers and students of the four primitives, chained, then the
chain evaluation, the robustness grid and a t-SNE, in one resumable command (apricot.tools.pipeline)."""

from __future__ import annotations

from apricot.cli.args import add_device, non_negative_int, positive_float, positive_int, seed, share
from apricot.rl import interrupts
from apricot.sim.worlds import DEFAULT_NUM_ENVS, resolve_device
from apricot.tools.pipeline import STAGES, TRAINED, PipelineConfig, run_pipeline


def run(args) -> None:
  resolve_device(args.device)  # fail fast on --device cuda without a GPU
  interrupts.install()  # SIGTERM ends a stage's training as Ctrl-C does: saved, then exit 143
  given = dict(num_envs=args.num_envs, eval_envs=args.eval_envs, seed=args.seed,
               minutes_per_stage=args.minutes_per_stage, max_iterations=args.max_iterations, stop_at=args.stop_at,
               per_shape=args.per_shape, crossing_seeds=args.crossing_seeds,
               set_teacher=tuple(args.set_teacher) if args.set_teacher is not None else None,
               set_student=tuple(args.set_student) if args.set_student is not None else None)
  run_pipeline(args.out, given, args.device, more=args.more_minutes, log=lambda s: print(s, flush=True))


def register(sub) -> None:
  p = sub.add_parser(
    "pipeline", help="the whole skill in one resumable command: banks, teachers, students, evaluation",
    description=f"Stages, in order: {', '.join(s.name for s in STAGES)}. Each writes into OUT/STAGE/ and, once "
                "done, OUT/STAGE/done.json; a later call skips the done stages and resumes at the first other one. "
                "A teacher or student stage is done when its training has reached its budget once (or --stop-at); "
                "it then keeps model_best.pt and model_final.pt, not the periodic model_<iteration>.pt, and writes "
                "the inference weights of the one it hands on as OUT/STAGE/policy.pt. OUT/pipeline.json "
                "holds the configuration (every option below but --device and --more-minutes): a later call with "
                "other values is refused, options left out take the stored ones. OUT/summary.md and summary.json "
                "hold the table printed after each stage, with the done stages' sum.")
  p.add_argument("--out", required=True, help="the pipeline's folder (created; a later call resumes it)")
  p.add_argument("--num-envs", type=positive_int, default=None,
                 help=f"worlds of every bank and training stage (default {DEFAULT_NUM_ENVS['cuda']} on a GPU, "
                      f"{DEFAULT_NUM_ENVS['cpu']} on the CPU)")
  p.add_argument("--minutes-per-stage", type=positive_float, default=None,
                 help="wall-clock budget of each teacher and student stage (default "
                      f"{PipelineConfig.minutes_per_stage:g})")
  p.add_argument("--max-iterations", type=positive_int, default=None,
                 help="also end a teacher or student stage's budget after this many iterations (default: the "
                      "minutes alone)")
  p.add_argument("--stop-at", type=share, default=None, metavar="F",
                 help="also end a teacher or student stage's budget after the same-start evaluation that reaches F "
                      "in (0, 1] (as for apricot train: a teacher's handed-over success, primitive_d's its success, "
                      "a student's share of its teacher's; "
                      "default: the budget alone)")
  p.add_argument("--eval-envs", type=positive_int, default=None,
                 help="worlds of each evaluation: a policy from its own bank, the chains, the grid's batches "
                      f"(default {DEFAULT_NUM_ENVS['cuda']} on a GPU, {DEFAULT_NUM_ENVS['cpu']} on the CPU)")
  p.add_argument("--per-shape", type=positive_int, default=None,
                 help=f"initial states per grid shape of the robustness grid (default {PipelineConfig.per_shape})")
  p.add_argument("--crossing-seeds", type=non_negative_int, default=None, metavar="N",
                 help="as for apricot train: crossing starts posed to seed each teacher's curriculum (default "
                      f"{PipelineConfig.crossing_seeds})")
  p.add_argument("--seed", type=seed, default=None, help="seed of every stage (default 0)")
  p.add_argument("--set-teacher", action="append", metavar="KEY=VALUE", default=None,
                 help="a --set of apricot train for every teacher, or for one primitive's with a prefix "
                      "(repeatable; reward.w_det=10.0, num_steps_per_env=32, b:reward.w_span=2 ...)")
  p.add_argument("--set-student", action="append", metavar="KEY=VALUE", default=None,
                 help="a StudentConfig field for every student, over each task's defaults, or for one "
                      "primitive's with a prefix (repeatable; learning_rate=1e-3, c:loss=both ...)")
  p.add_argument("--more-minutes", choices=TRAINED, default=None, metavar="STAGE",
                 help="give a done teacher or student stage another budget (resuming its last checkpoint), "
                      "then run the stages after it; refused once a stage built on it is done")
  add_device(p)
  p.set_defaults(run=run)
