"""`hexa sweep SPEC`: the command."""
from __future__ import annotations




from offboard.argtypes import non_negative_int, positive_int, writable_dir, writable_file
from sitl.sweep.spec import GROUPS, builtin_specs, load_spec
from sitl.sweep.cases import save_case
from sitl.sweep.runner import SweepResult, run_sweep
from sitl.sweep.report import write_json


# ---------------------------------------------------------------------------
# CLI


def add_arguments(p) -> None:
    """The flags of `hexa sweep`."""
    p.add_argument("spec", metavar="SPEC", help=f"sweep spec TOML file or built-in name ({', '.join(builtin_specs())})")
    p.add_argument("--samples", type=positive_int, metavar="N", help="random environments (overrides the spec)")
    p.add_argument("--seed", type=non_negative_int, metavar="N", help="sampling seed (overrides the spec)")
    p.add_argument("--holdout", action="store_true",
                   help="sample the spec's holdout_seed: environments no tuning has seen (the verdict to report)")
    p.add_argument("--group", action="append", choices=list(GROUPS), metavar="GROUP",
                   help=f"fly only these groups ({', '.join(GROUPS)}); repeatable")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override for every run (config key or scenario.* key); repeatable")
    p.add_argument("--workers", type=positive_int, metavar="N", help="local worker processes (default: all cores)")
    p.add_argument("--dask", metavar="ADDRESS", help="run on a Dask distributed cluster, e.g. tcp://scheduler:8786")
    p.add_argument("--json", metavar="PATH", help="write every run (values, overrides, verdict, metrics) as JSON")
    p.add_argument("--plot", metavar="PATH", default="sweep.png", help="PNG of verdicts over the swept parameters (default: %(default)s)")
    p.add_argument("--no-plot", action="store_true", help="do not draw the plot")
    p.add_argument("--out", metavar="DIR", default="sweep-failures", help="folder for failing runs as scenario files (default: %(default)s)")
    p.add_argument("--max-saved", type=non_negative_int, default=200, metavar="N", help="save at most N failing runs (default: %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--strict", action="store_true", help="exit 1 if any run with the tank fails its verdict")


def save_failures(res: SweepResult, out_dir, max_saved: int) -> dict:
    """Every failing run (up to max_saved) as a scenario file, and an index
    of them (``failures.md``) with each one's computed reason: what failed,
    and for a tracking miss whether the push was feasible by statics."""
    from pathlib import Path
    from sitl.sweep.verdict import failed_checks
    saved = {}
    rows = []
    for c, v in zip(res.cases, res.verdicts):
        if not v["ok"] and len(saved) < max_saved:
            saved[c.id] = save_case(c, v, out_dir, res.spec)
            why = failed_checks(v) if "error" not in v else [v["error"]]
            rows.append(f"| `{saved[c.id].name}` | {'; '.join(why)} |")
    if rows:
        head = [f"# Failing runs of `hexa sweep {res.spec.source}` (seed {res.spec.seed})", "",
                "Written by the sweep; each file reproduces alone (`hexa sim --transport inproc --scenario FILE`).",
                "\"infeasible by statics\": at the commanded attitude and peak force no rotor solution within the",
                "true rotors' limits exists (true mass, CoM, thrust factors, sag at the flight's end, steady wind):",
                "outside the envelope of a push at the operator's attitude, whatever the controller.",
                "\"common thrust gain\": the rotors' median gain over their curve; free flight reads only gain/mass and",
                "gain/inertia, so it is observable against the inertia or the mass when the model has one right, else",
                "unobservable by free flight; the push error is what the identification in use leaves of it.", "",
                "| file | why |", "|---|---|"]
        (Path(out_dir) / "failures.md").write_text("\n".join(head + rows) + "\n")
    return saved


def sweep_main(args) -> int:
    from sitl.sweep.report import format_table, plot_verdicts
    spec = load_spec(args.spec, samples=args.samples, seed=args.seed, extra_sets=args.set or (),
                     groups=args.group or None, holdout=args.holdout)
    # every output is checked before the runs, not after them
    if args.json:
        writable_file(args.json, "--json")
    if not args.no_plot and args.plot:
        writable_file(args.plot, "--plot")
    if args.max_saved:
        writable_dir(args.out, "--out")
    res = run_sweep(spec, workers=args.workers, dask=args.dask, progress=not args.no_progress)
    saved = save_failures(res, args.out, args.max_saved)
    print(format_table(res))
    n_fail = sum(not v["ok"] for v in res.verdicts)
    if n_fail:
        more = f" (first {len(saved)})" if len(saved) < n_fail else ""
        print(f"{n_fail} failing runs saved{more} as scenario files in {args.out}/")
    if args.json:
        write_json(res, args.json, saved)
        print(f"runs       {args.json}")
    if not args.no_plot and args.plot:
        plot_verdicts(res, args.plot)
        print(f"plot       {args.plot}")
    if args.strict and any(not v["ok"] for c, v in zip(res.cases, res.verdicts) if c.group != "no-tank"):
        return 1
    return 0
