"""The paper's cost tables beside ours: its efficiency table (training time and inference rate against DP)
from a benchmarks/policy_speed.py run, and its appendix parameter table counted from our models.

PAPER_* hold the paper's numbers exactly as printed.
"""

from __future__ import annotations

from gaudp.variants import VARIANTS

# Efficiency table (tab:efficiency, Lift Barrier; training on A100, inference on RTX 5090) and the
# appendix parameter table (tab:param-table, 2 agents).
PAPER_EFFICIENCY = {
    "DP": {"train_gpu_h": 4.8, "fps": 1.49, "params_2arm": 129.949e6},
    "DP3(XYZ)": {"train_gpu_h": 2.5, "fps": 1.57, "params_2arm": None},
    "GauDP": {"train_gpu_h": 6.5, "fps": 1.28, "params_2arm": 129.959e6},
}
# The appendix parameter table (tab:param-table): millions of parameters per arm count.
PAPER_PARAMETERS_M = {
    "DP": {2: 129.949, 3: 163.584, 4: 197.130},
    "GauDP (policy)": {2: 129.959, 3: 163.594, 4: 197.140},
    "LargeDP": {2: 721.286, 3: 956.335, 4: 1191.0},
    "GauDP-full": {2: 750.505, 3: 784.140, 4: 817.686},
}

# the sampling protocols whose policy call rates the efficiency table and plot show: (the run's timing key
# suffix, label); the first is the paper's (its FPS is DDPM-100's)
CALL_PROTOCOLS = (("ddpm100", "DDPM-100"), ("ddpm10", "DDPM-10"))


def fmt_params(n: float | None) -> str:
    return "-" if n is None else f"{n / 1e6:.3f}M"


def efficiency_rows(run: dict) -> list[tuple[str, str, str]]:
    """(key in the run's results, label, the paper's row or '') per method a policy_speed run timed, in the
    variant table's order. A run's results are keyed by variant name; a run whose GauDP ran its reconstructor's
    blocks in another dtype (policy_speed --recon-dtype) names GauDP by that dtype and also timed it in float32
    as "gaudp_fp32", the row right after it."""
    res, dtype = run["results"], run.get("recon_dtype", "float32")
    rows = []
    for v in VARIANTS:
        if v.name not in res:
            continue
        label = f"GauDP, reconstructor in {dtype}" if v.name == "gaudp" and dtype != "float32" else v.label
        rows.append((v.name, label, v.label))
        if v.name == "gaudp" and "gaudp_fp32" in res:
            rows.append(("gaudp_fp32", "GauDP, reconstructor in float32", ""))
    return rows


def efficiency_table_markdown(run: dict) -> list[str]:
    """One policy_speed run as the paper's efficiency table: train step time and policy calls/s per method,
    each as a ratio to DP measured in the same run, beside the paper's hours and FPS and their ratio to DP."""
    res, dp = run["results"], run["results"]["dp"]
    paper_dp = PAPER_EFFICIENCY["DP"]
    lines = [
        f"Measured in one run ({run.get('preset')} preset, {run.get('arms', 2)} arms, device {run.get('device')}, "
        f"{run.get('threads')} thread(s), batch {run.get('batch_size')}, reconstructor {run.get('recon')}, "
        f"random inputs; `{run['path']}`). Ratios are to DP in the same run.",
        "",
        "| Method | params (ours) | train step s (x DP) | "
        + "".join(f"calls/s {label} (x DP) | " for _, label in CALL_PROTOCOLS)
        + "paper train GPU h (x DP) | paper FPS (x DP) |",
        "|---" * (5 + len(CALL_PROTOCOLS)) + "|",
    ]
    for name, label, paper_row in efficiency_rows(run):
        r = res[name]
        # the paper's numbers (Lift Barrier, 2 arms), by the variant's own label
        p = PAPER_EFFICIENCY.get(paper_row) if run.get("arms", 2) == 2 else None
        params = fmt_params(r["params"]) + (
            f" ({fmt_params(r['params_full'])} full)" if "params_full" in r else ""
        )

        def calls(c: str, r=r) -> str:
            """The rate of protocol c; a dense policy has one expansion per call, compared with DP's c."""
            s = r.get(f"chunk_{c}_s", r.get("chunk_dense_s"))
            tag = " one expansion" if f"chunk_{c}_s" not in r and s is not None else ""
            return "-" if s is None else f"{1 / s:.2f} ({dp[f'chunk_{c}_s'] / s:.2f}x{tag})"

        paper_h = (
            "-" if p is None else f"{p['train_gpu_h']} ({p['train_gpu_h'] / paper_dp['train_gpu_h']:.2f}x)"
        )
        paper_fps = "-" if p is None else f"{p['fps']} ({p['fps'] / paper_dp['fps']:.2f}x)"
        lines.append(
            f"| {label} | {params} | {r['train_step_s']:.3f} ({r['train_step_s'] / dp['train_step_s']:.2f}x) | "
            + "".join(f"{calls(c)} | " for c, _ in CALL_PROTOCOLS)
            + f"{paper_h} | {paper_fps} |"
        )
    return lines


def parameter_table_markdown(
    presets: tuple[str, ...] = ("paper", "cpu"), arms: tuple[int, ...] = (2, 3, 4)
) -> str:
    """The paper's parameter table beside ours, counted from the models at each preset (millions)."""
    from gaudp.policy.params import parameter_rows

    ours = {p: parameter_rows(p, arms) for p in presets}
    head = " | ".join(f"ours, `{p}` preset" for p in presets)
    lines = [f"| model | arms | paper | {head} |", "|---" * (3 + len(presets)) + "|"]
    for row, paper in PAPER_PARAMETERS_M.items():
        for a in arms:
            cells = " | ".join(f"{ours[p][row][a] / 1e6:.3f} M" for p in presets)
            lines.append(f"| {row} | {a} | {paper[a]:.3f} M | {cells} |")
    return "\n".join(lines)
