"""The paper's results and claims about its grid, checked against measured cells by one stated rule.

Success rates are compared with Fisher's exact test (two-sided) on the two cells' successes out of
their trials, strain with the Mann-Whitney U test (two-sided) on the two cells' per-trial strains.
The p-values of a task's claims are corrected together with Holm's step-down method (`judge`); the
uncorrected p stands beside. A comparison is "reproduced" when the measured difference has the
paper's sign and the corrected p < 0.05, "same direction, not significant" when it has the sign but
not the significance, "no difference" when the two are equal, and "opposite direction" (with
"significant" when the corrected p < 0.05) otherwise. A claim that a configuration never succeeds
is reproduced when every one of its cells has no success. docs/results/judgement.md states the rule
for the grid's reruns.
"""

from __future__ import annotations

from dataclasses import dataclass

from scipy.stats import fisher_exact, mannwhitneyu
from statsmodels.stats.multitest import multipletests

ALPHA = 0.05

# The paper's success rates on the real robot (20 runs each), (random, VITaL). None: only in the
# paper's figure, not its text. DP visuo-tactile follows from "+5 points, 20% fewer failures".
PAPER = {
    "usb_plug": {("act", "vision"): (0.20, 0.85), ("act", "visuotactile"): (0.90, 0.95),
                 ("diffusion", "vision"): (0.45, 0.75), ("diffusion", "visuotactile"): (0.75, 0.80),
                 ("diffusion", "tactile"): (0.0, 0.0), ("act", "tactile"): None},
}
# change of the median strain from pretraining (the paper gives it for usb_plug only)
PAPER_STRAIN_CHANGE = {"usb_plug": {("act", "visuotactile"): -0.08, ("diffusion", "visuotactile"): -0.13,
                                    ("act", "vision"): -0.20, ("diffusion", "vision"): -0.17}}


@dataclass(frozen=True)
class Claim:
    """``kind``: "higher success" or "lower strain" of cells[1] than cells[0], or "no success" in
    any of ``cells``. ``paper``: what the paper measured, as it says it."""

    text: str
    kind: str
    cells: tuple[str, ...]
    paper: str


def _block_claims(task: str) -> list[Claim]:
    """What the paper says of both block tasks (its figure gives the rates; its text only this). It
    ran vision-only and visuo-tactile agents there: tactile-only ones cannot find blocks placed at
    random (its text says "vision-only", which its figure and the next paragraph contradict)."""
    claims = []
    for policy, label in (("act", "ACT"), ("diffusion", "DP")):
        for modality, words in (("visuotactile", "visuo-tactile"), ("vision", "vision-only")):
            paper = ("raised (figure); the conclusion: 30% -> 95%, policy not named"
                     if task == "cube_stack" and modality == "visuotactile" else "raised (figure)")
            claims.append(Claim(f"pretraining raises {words} success ({label})", "higher success",
                                (f"{policy}_{modality}_random", f"{policy}_{modality}_vital"), paper))
    if task == "cube_stack":
        claims += [Claim(f"touch lowers success without pretraining ({label})", "higher success",
                         (f"{policy}_visuotactile_random", f"{policy}_vision_random"), "\"significantly decreased\"")
                   for policy, label in (("act", "ACT"), ("diffusion", "DP"))]
    return claims


CLAIMS = {
    "rect_stack": _block_claims("rect_stack"),
    "cube_stack": _block_claims("cube_stack"),
    "usb_plug": [
        Claim("pretraining raises vision-only success (ACT)", "higher success",
              ("act_vision_random", "act_vision_vital"), "20% -> 85%"),
        Claim("pretraining raises vision-only success (DP)", "higher success",
              ("diffusion_vision_random", "diffusion_vision_vital"), "45% -> 75%"),
        Claim("pretraining raises visuo-tactile success (ACT)", "higher success",
              ("act_visuotactile_random", "act_visuotactile_vital"), "90% -> 95%"),
        Claim("pretraining raises visuo-tactile success (DP)", "higher success",
              ("diffusion_visuotactile_random", "diffusion_visuotactile_vital"), "75% -> 80%"),
        Claim("touch raises success, random encoders (ACT)", "higher success",
              ("act_vision_random", "act_visuotactile_random"), "20% -> 90%"),
        Claim("touch raises success, random encoders (DP)", "higher success",
              ("diffusion_vision_random", "diffusion_visuotactile_random"), "45% -> 75%"),
        Claim("pretraining lowers the strain, vision-only (ACT)", "lower strain",
              ("act_vision_random", "act_vision_vital"), "-20%"),
        Claim("pretraining lowers the strain, vision-only (DP)", "lower strain",
              ("diffusion_vision_random", "diffusion_vision_vital"), "-17%"),
        Claim("pretraining lowers the strain, visuo-tactile (ACT)", "lower strain",
              ("act_visuotactile_random", "act_visuotactile_vital"), "-8%"),
        Claim("pretraining lowers the strain, visuo-tactile (DP)", "lower strain",
              ("diffusion_visuotactile_random", "diffusion_visuotactile_vital"), "-13%"),
        Claim("tactile-only ACT: random encoders beat pretrained ones", "higher success",
              ("act_tactile_vital", "act_tactile_random"), "random > VITaL (rates not given)"),
        Claim("tactile-only DP never succeeds", "no success",
              ("diffusion_tactile_random", "diffusion_tactile_vital"), "0% and 0%"),
    ],
}


def signed_percent(change: float) -> str:
    """A relative change as "+12%" / "-8%" ("+0%", never "-0%", for a change that rounds to none)."""
    return f"{round(100 * change):+d}%"


def _fisher(a: int, n: int, b: int, m: int) -> float:
    """Two-sided p of Fisher's exact test: a of n against b of m."""
    return float(fisher_exact([[a, n - a], [b, m - b]]).pvalue)


def _comparison(difference: float, p: float) -> str:
    if difference == 0:
        return "no difference"
    if difference > 0:
        return "reproduced" if p < ALPHA else "same direction, not significant"
    return "opposite direction, significant" if p < ALPHA else "opposite direction"


def check(claim: Claim, results: dict[str, dict]) -> dict:
    """{"measured": text, "p": p-value or None, "verdict": text} of one claim on evaluated cells
    (`vital eval` summaries by cell name, with per-trial records), the claim taken alone (its p
    uncorrected; `judge` corrects a task's claims together); comparisons also give "difference"
    (positive: the paper's direction), success comparisons "milestones": how many trials of each
    cell reached each stage of the task, with Fisher's p (uncorrected: they describe, not judge)."""
    missing = [name for name in claim.cells if name not in results]
    if missing:
        return {"measured": "not run: " + ", ".join(missing), "p": None, "verdict": "not run"}
    cells = [results[name] for name in claim.cells]
    wins = [round(r["success_rate"] * r["trials"]) for r in cells]
    if claim.kind == "no success":
        measured = " and ".join(f"{w}/{r['trials']}" for w, r in zip(wins, cells))
        return {"measured": measured, "p": None, "verdict": "reproduced" if not any(wins) else "contradicted"}
    if claim.kind == "higher success":
        (a, b), (n, m) = wins, (cells[0]["trials"], cells[1]["trials"])
        p = _fisher(a, n, b, m)
        stages = [(stage, cells[0]["milestones"][stage], cells[1]["milestones"].get(stage, 0))
                  for stage in cells[0].get("milestones", {})]
        reached = ", ".join(f"{stage} {x} -> {y} (p {_fisher(x, n, y, m):.2g})" for stage, x, y in stages)
        return {"measured": f"{a}/{n} -> {b}/{m}", "p": p, "verdict": _comparison(b / m - a / n, p),
                "difference": b / m - a / n, "milestones": reached}
    if claim.kind == "lower strain":
        if any("per_trial" not in r for r in cells):
            return {"measured": "per-trial strains not recorded", "p": None, "verdict": "not judged"}
        before, after = ([t["strain"] for t in r["per_trial"]] for r in cells)
        p = float(mannwhitneyu(before, after, alternative="two-sided").pvalue)
        median_before, median_after = cells[0]["strain_median"], cells[1]["strain_median"]
        change = median_after / median_before - 1 if median_before > 0 else 0.0
        return {"measured": f"{median_before:.3f} -> {median_after:.3f} px ({signed_percent(change)})", "p": p,
                "verdict": _comparison(median_before - median_after, p), "difference": median_before - median_after}
    raise ValueError(f"claim {claim.text!r}: unknown kind {claim.kind!r}")


def judge(task: str, results: dict[str, dict]) -> list[tuple[Claim, dict]]:
    """Every claim of the task checked on ``results``, the p-values of those that have one corrected
    together by Holm's method: each such outcome gets "p_holm" and its verdict by it ("p" stays the
    uncorrected value). A comparison whose cells are not run yet stays in the family with p = 1, so
    that a grid part-way through a rerun never corrects less than the whole grid will."""
    outcomes = [(claim, check(claim, results)) for claim in CLAIMS[task]]
    tested = [outcome for _, outcome in outcomes if outcome["p"] is not None]
    pending = sum(1 for claim, outcome in outcomes if outcome["verdict"] == "not run" and claim.kind != "no success")
    if tested:
        family = [outcome["p"] for outcome in tested] + [1.0] * pending
        corrected = multipletests(family, alpha=ALPHA, method="holm")[1][:len(tested)]
        for outcome, p_holm in zip(tested, corrected):
            outcome["p_holm"] = float(p_holm)
            outcome["verdict"] = _comparison(outcome["difference"], float(p_holm))
    return outcomes


def compare(first: dict, second: dict) -> dict:
    """Two evaluation records (`vital eval` summaries with per-trial records) compared as the claims
    are: successes and each task stage's count with Fisher's exact test, per-trial strain with the
    Mann-Whitney U test (both two-sided). {"success": (a, n, b, m, p), "stages": {stage: (a, b, p)},
    "strain": (median, median, p) or None}."""
    n, m = first["trials"], second["trials"]
    a, b = (round(r["success_rate"] * r["trials"]) for r in (first, second))
    stages = {stage: (x, second.get("milestones", {}).get(stage, 0))
              for stage, x in first.get("milestones", {}).items()}
    strain = None
    if "per_trial" in first and "per_trial" in second:
        before, after = ([t["strain"] for t in r["per_trial"]] for r in (first, second))
        strain = (first["strain_median"], second["strain_median"],
                  float(mannwhitneyu(before, after, alternative="two-sided").pvalue))
    return {"success": (a, n, b, m, _fisher(a, n, b, m)),
            "stages": {stage: (x, y, _fisher(x, n, y, m)) for stage, (x, y) in stages.items()}, "strain": strain}


def claims_table(task: str, results: dict[str, dict]) -> str:
    """The task's claims as a Markdown table, judged by `judge` (Holm-corrected p, the uncorrected beside)."""
    lines = ["| the paper's claim | paper | measured here | p (Holm) | p (uncorrected) | verdict "
             "| trials reaching each stage (uncorrected p) |",
             "|---|---|---|---|---|---|---|"]
    for claim, outcome in judge(task, results):
        p, p_holm = ("", "") if outcome["p"] is None else (f"{outcome['p']:.2g}", f"{outcome['p_holm']:.2g}")
        lines.append(f"| {claim.text} | {claim.paper} | {outcome['measured']} | {p_holm} | {p} | {outcome['verdict']} | "
                     f"{outcome.get('milestones', '')} |")
    return "\n".join(lines)
