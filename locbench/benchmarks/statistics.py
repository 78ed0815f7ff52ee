"""``locbench bench statistics``: the paired rule checked on simulated tables.

Simulates pairs of cells whose truth is known (:mod:`locbench.simulation`) and prints,
each over ``--tables`` tables, false separation rates, power and the family-wise rate
with and without Holm's correction; ``--out DIR`` writes ``statistics.csv`` and
``statistics.png``, ``--write-power-table`` rewrites the package's ``power.csv``
(:func:`locbench.simulation.seeds_for_power` reads it). Every case:
docs/methods/paired-rule.md, "The paired rule, checked by simulation".
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import time
from collections.abc import Sequence
from pathlib import Path

from locbench import simulation
from locbench.simulation import Conditions, FalseSeparation, FamilyRate, OneSeed, Power

SEEDS = (1, 3, 5)
SIGMAS_M = (0.0, 1.0)  # sigma_s: none, and large against the per-query noise of the median
RATIOS = (1.0, 2.0, 4.0)
POWER_SEEDS = (2, 3, 5, 8)
FAMILY = 16  # seq-length: 2 localizers x 4 values of T x 2 windowings
FAMILY_SEEDS = 3
PARTS = ("false", "power", "family", "one-seed")
RULES = {"today": "today (queries)", "unwidened": "hierarchical, unwidened", "new": "the rule"}


@dataclasses.dataclass(frozen=True)
class Results:
    """Every rate of one benchmark run."""

    conditions: Conditions
    false_separation: tuple[FalseSeparation, ...]
    power: tuple[Power, ...]
    family: FamilyRate | None
    seconds: float
    one_seed: tuple[OneSeed, ...] = ()


def measure(
    conditions: Conditions,
    tables: int,
    seed: int,
    *,
    seeds: Sequence[int] = SEEDS,
    sigmas_m: Sequence[float] = SIGMAS_M,
    ratios: Sequence[float] = RATIOS,
    power_seeds: Sequence[int] = POWER_SEEDS,
    family: int = FAMILY,
    parts: Sequence[str] = PARTS,
    progress: bool = False,
) -> Results:
    """The benchmark's rates (those of ``parts``), ``tables`` simulated tables (studies)
    each."""
    start = time.perf_counter()

    def note(text: str) -> None:
        if progress:
            print(f"  [{time.perf_counter() - start:6.0f} s] {text}", flush=True)

    false: list[FalseSeparation] = []
    for sigma in sigmas_m if "false" in parts else ():
        for n in seeds:
            c = dataclasses.replace(conditions, seed_sigma_m=sigma)
            found = simulation.false_separation(c, n, tables, seed)
            false.append(found)
            note(f"false separation, sigma_s {sigma} m, {n} seeds: new {_pct(found.new)}")
    power: list[Power] = []
    for ratio in ratios if "power" in parts else ():
        for n in power_seeds:
            power.append(simulation.power(conditions, n, ratio, tables, seed))
            note(f"power, {ratio} sigma_s, {n} seeds: {_pct(power[-1].power)}")
    rate = None
    if "family" in parts:
        rate = simulation.family_rate(conditions, FAMILY_SEEDS, family, tables, seed)
        note("family")
    single: list[OneSeed] = []
    for frames in simulation.ONE_SEED_FRAMES if "one-seed" in parts else ():
        for rho in simulation.ONE_SEED_RHOS:
            c = dataclasses.replace(conditions, rho=rho, frames=frames)
            single.append(simulation.one_seed(c, tables, seed))
            note(f"one seed, {frames} frames, rho {rho}: {_pct(single[-1].false)}")
    seconds = time.perf_counter() - start
    return Results(conditions, tuple(false), tuple(power), rate, seconds, tuple(single))


def _pct(rate: simulation.Rate) -> str:
    return f"{100 * rate.rate:5.1f} % ± {100 * rate.stderr:.1f}"


def conditions_text(c: Conditions, tables: int) -> str:
    """One paragraph naming what the tables were simulated from."""
    return (
        f"{tables} simulated tables per entry; per cell {c.sequences} test sequences of "
        f"{c.frames} frames; per-query error {c.median_m} m + seed offset (normal, sigma_s) "
        f"+ {c.scale_m} m x log-normal(sigma {c.sigma}), AR(1) rho {c.rho} along each "
        f"sequence, {c.shared:.0%} of its log-variance shared by all seeds and both cells; "
        f"{_blocks_text(c.block)}, {c.resamples} replicates, level {c.level}; "
        f"power and family at sigma_s {c.seed_sigma_m} m. Rates ± one Monte Carlo "
        "standard error."
    )


def _blocks_text(block: int | str) -> str:
    if block == simulation.FORMER_BLOCK or not isinstance(block, str):
        return f"moving blocks of {block} frames"
    return "moving blocks chosen from the data"


def report(results: Results, tables: int) -> str:
    """The benchmark's tables as text."""
    lines = [conditions_text(results.conditions, tables), ""]
    if results.false_separation:
        lines += _false_lines(results)
    if results.power:
        lines += _power_lines(results)
    fam = results.family
    if fam is not None:
        lines.append(
            f"Family-wise false-finding rate, {fam.comparisons} null comparisons of "
            f"{fam.seeds} seeds each (a seq-length-sized study): without Holm "
            f"{_pct(fam.without_holm)}, with Holm {_pct(fam.with_holm)}"
        )
    if results.one_seed:
        lines += [""] + _one_seed_lines(results)
    if math.isfinite(results.seconds):
        lines.append(f"({results.seconds:.0f} s)")
    return "\n".join(lines)


def _false_lines(results: Results) -> list[str]:
    lines = ["False separation (two cells of one distribution; at most 5 % wanted):"]
    lines.append(
        f"  {'sigma_s':>8} {'seeds':>5}  {'today (queries only)':>22}  "
        f"{'hierarchical, unwidened':>24}  {'new (the rule)':>16}"
    )
    for f in results.false_separation:
        lines.append(
            f"  {f.seed_sigma_m:>6} m {f.seeds:>5}  {_pct(f.today):>22}  "
            f"{_pct(f.unwidened):>24}  {_pct(f.new):>16}"
        )
    lines.append("")
    return lines


def _one_seed_lines(results: Results) -> list[str]:
    c = results.conditions
    lines = [
        f"One seed, no training noise ({c.sequences} walks per cell): false separation "
        "(at most 5 % wanted) by the rule and by the former blocks of "
        f"{simulation.FORMER_BLOCK} frames, and the rule's power for a difference of "
        f"{simulation.POWER_SDS:g} query-noise standard deviations (sd: of the difference "
        "of the two cells' medians):",
        f"  {'frames':>6} {'rho':>5} {'sd':>8}  {'the rule':>14}  "
        f"{f'blocks of {simulation.FORMER_BLOCK}':>14}  {'power':>14}",
    ]
    for r in results.one_seed:
        lines.append(
            f"  {r.frames:>6} {r.rho:>5} {r.query_sd_m:>6.3f} m  {_pct(r.false):>14}  "
            f"{_pct(r.false_former):>14}  {_pct(r.power):>14}"
        )
    return lines


def _power_lines(results: Results) -> list[str]:
    lines = ["Power of the new rule (cell b worse by ratio x sigma_s on every query):"]
    seeds = sorted({p.seeds for p in results.power})
    lines.append("  ratio " + "".join(f"{f'{n} seeds':>16}" for n in seeds) + "   80 % from")
    for ratio in sorted({p.ratio for p in results.power}):
        row = {p.seeds: p.power for p in results.power if p.ratio == ratio}
        enough = [n for n in seeds if row[n].rate >= 0.8]
        first = f"{min(enough)} seeds" if enough else f"more than {max(seeds)}"
        cells = "".join(f"{_pct(row[n]):>16}" for n in seeds)
        lines.append(f"  {ratio:>5} {cells}   {first}")
    lines.append("")
    return lines


def write_csv(results: Results, path: Path) -> None:
    """Every rate as one CSV row: kind, sigma_s, seeds, ratio, rule, rate, stderr, n."""
    rows = []
    for f in results.false_separation:
        for rule, rate in (("today", f.today), ("unwidened", f.unwidened), ("new", f.new)):
            rows.append(("false_separation", f.seed_sigma_m, f.seeds, 0.0, rule, rate))
    sigma = results.conditions.seed_sigma_m
    for p in results.power:
        rows.append(("power", sigma, p.seeds, p.ratio, "new", p.power))
    fam = results.family
    if fam is not None:
        rows.append(("family_wise", sigma, fam.seeds, 0.0, "new", fam.without_holm))
        rows.append(("family_wise", sigma, fam.seeds, 0.0, "new+holm", fam.with_holm))
    rows = [(*row, "", "", "") for row in rows]
    for r in results.one_seed:
        where = (r.rho, r.frames, f"{r.query_sd_m:.6f}")
        rows.append(("one_seed_false", 0.0, 1, 0.0, "new", r.false, *where))
        rows.append(("one_seed_false", 0.0, 1, 0.0, "former", r.false_former, *where))
        rows.append(("one_seed_power", 0.0, 1, simulation.POWER_SDS, "new", r.power, *where))
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(
            ["kind", "seed_sigma_m", "seeds", "ratio", "rule", "rate", "stderr", "n"]
            + ["rho", "frames", "query_sd_m"]
        )
        for kind, s, n, ratio, rule, rate, *where in rows:
            writer.writerow(
                [kind, s, n, ratio, rule, f"{rate.rate:.4f}", f"{rate.stderr:.4f}", rate.n] + where
            )


def read_results(path: Path, conditions: Conditions) -> Results:
    """The rates a :func:`write_csv` file holds (to redraw or report them again)."""

    def rate(row: dict[str, str]) -> simulation.Rate:
        return simulation.Rate(float(row["rate"]), float(row["stderr"]), int(row["n"]))

    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    false: dict[tuple[float, int], dict[str, simulation.Rate]] = {}
    power, family = [], {}
    single: dict[tuple[float, int, float], dict[str, simulation.Rate]] = {}
    for row in rows:
        if row["kind"].startswith("one_seed_"):
            where = (float(row["rho"]), int(row["frames"]), float(row["query_sd_m"]))
            single.setdefault(where, {})[f"{row['kind']}:{row['rule']}"] = rate(row)
            continue
        key = (float(row["seed_sigma_m"]), int(row["seeds"]))
        if row["kind"] == "false_separation":
            false.setdefault(key, {})[row["rule"]] = rate(row)
        elif row["kind"] == "power":
            power.append(Power(float(row["ratio"]), key[1], rate(row)))
        elif row["kind"] == "family_wise":
            family[row["rule"]] = (key[1], rate(row))
    fam = None
    if family:
        seeds = family["new"][0]
        fam = FamilyRate(FAMILY, seeds, family["new"][1], family["new+holm"][1])
    return Results(
        conditions,
        tuple(
            FalseSeparation(n, sigma, r["today"], r["unwidened"], r["new"])
            for (sigma, n), r in false.items()
        ),  # fmt: skip
        tuple(power),
        fam,
        math.nan,
        tuple(
            OneSeed(
                rho,
                frames,
                sd,
                r["one_seed_false:new"],
                r["one_seed_false:former"],
                r["one_seed_power:new"],
            )
            for (rho, frames, sd), r in single.items()
        ),  # fmt: skip
    )


def write_figure(results: Results, path: Path) -> None:
    """Two panels: false separation by seeds (both rules, both sigma_s), power by seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    for sigma in sorted({f.seed_sigma_m for f in results.false_separation}):
        rows = [f for f in results.false_separation if f.seed_sigma_m == sigma]
        x = [f.seeds for f in rows]
        for rule, style in (("today", "--"), ("unwidened", ":"), ("new", "-")):
            rates = [getattr(f, rule) for f in rows]
            left.errorbar(x, [100 * r.rate for r in rates], [200 * r.stderr for r in rates],
                          fmt=f"o{style}", capsize=3,
                          label=f"{RULES[rule]}, sigma_s {sigma} m")  # fmt: skip
    left.axhline(5, color="k", lw=0.8)
    left.set(xlabel="seeds per cell", ylabel="false separation (%)", ylim=(0, 100),
             title="Two cells of one distribution (line: 5 %)")  # fmt: skip
    left.set_xticks(sorted({f.seeds for f in results.false_separation}))
    left.legend(fontsize=7)
    for ratio in sorted({p.ratio for p in results.power}):
        rows = [p for p in results.power if p.ratio == ratio]
        right.errorbar([p.seeds for p in rows], [100 * p.power.rate for p in rows],
                       [200 * p.power.stderr for p in rows], fmt="o-", capsize=3,
                       label=f"difference {ratio:g} sigma_s")  # fmt: skip
    right.axhline(80, color="k", lw=0.8)
    right.set(xlabel="seeds per cell", ylabel="power (%)", ylim=(0, 100),
              title="Hierarchical rule's power")  # fmt: skip
    right.legend(fontsize=7)
    fig.suptitle("Error bars: ± 2 Monte Carlo standard errors", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="locbench bench statistics", description=__doc__)
    parser.add_argument("--tables", type=int, default=500, help="simulated tables per entry")
    parser.add_argument("--seed", type=int, default=0, help="the simulation's seed")
    parser.add_argument("--resamples", type=int, default=Conditions.resamples,
                        help="bootstrap replicates per comparison")  # fmt: skip
    parser.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS),
                        help="which rates to simulate (default: all)")  # fmt: skip
    parser.add_argument("--out", type=Path, help="folder for statistics.csv and statistics.png")
    parser.add_argument("--redraw", type=Path, metavar="CSV",
                        help="simulate nothing: report (and draw into --out) a "
                        "statistics.csv")  # fmt: skip
    parser.add_argument("--write-power-table", action="store_true",
                        help=f"rewrite {simulation.POWER_TABLE.name} in the package")  # fmt: skip
    args = parser.parse_args(argv)
    if args.tables < 2:
        parser.error("--tables must be at least 2")
    if args.resamples < 100:
        parser.error("--resamples must be at least 100")
    if args.write_power_table and "power" not in args.parts:
        parser.error("--write-power-table needs the power part (--parts ... power)")
    conditions = dataclasses.replace(Conditions(), resamples=args.resamples)
    if args.redraw:
        try:
            results = read_results(args.redraw, conditions)
        except (OSError, KeyError, ValueError) as exc:
            parser.error(f"--redraw {args.redraw}: not a statistics.csv ({exc})")
        tables = min((f.new.n for f in results.false_separation), default=args.tables)
        print(report(results, tables))
        if args.out:
            args.out.mkdir(parents=True, exist_ok=True)
            write_figure(results, args.out / "statistics.png")
            print(f"wrote {args.out / 'statistics.png'}")
        return 0
    print(conditions_text(conditions, args.tables), flush=True)
    results = measure(conditions, args.tables, args.seed, parts=args.parts, progress=True)
    print(report(results, args.tables))
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        write_csv(results, args.out / "statistics.csv")
        write_figure(results, args.out / "statistics.png")
        print(f"wrote {args.out / 'statistics.csv'} and {args.out / 'statistics.png'}")
    if args.write_power_table:
        simulation.write_power_table(results.power)
        print(f"wrote {simulation.POWER_TABLE}")
    return 0
