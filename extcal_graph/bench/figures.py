"""The figures of docs/benchmarks.md (docs/img/bench_*.png), drawn by scripts/bench/report.py from
the numbers it computes (extcal_graph.bench.analysis)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from extcal_graph.atomic import write_bytes_atomic


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, path: Path) -> None:
    """Write `fig` as a PNG (atomic, at most 200 kB) and close it."""
    import io

    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    data = buf.getvalue()
    if len(data) > 200_000:
        raise RuntimeError(f"{path.name} is {len(data)} bytes (> 200 kB)")
    write_bytes_atomic(path, data, mode=0o644)


def accuracy(by_v: dict, order: list[str], crlb: dict, rows: list[dict], cams: list[str],
             path: Path) -> None:  # fmt: skip
    """Box plot of the translation error per variant, and sqrt(CRLB)."""
    plt = _pyplot()

    fig, ax = plt.subplots(figsize=(8.5, 3.6), dpi=90)
    data, labels = [], []
    for v in order:
        t = [r["trans_err_mm"] for r in by_v[v] if r.get("solved")]
        data.append(np.maximum(t, 1e-4))
        labels.append(v.replace("_", "\n"))
    data.append([np.sqrt(v["trans_mse_mm2"]) for v in crlb.values()])
    labels.append("sqrt\n(CRLB)")
    ax.boxplot(data, whis=(5, 95), showfliers=True, flierprops={"markersize": 2})
    ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=7)
    ax.set_yscale("log")
    ax.set_ylabel("translation error (mm)")
    ax.set_title(
        f"Default rig, {len({r['seed'] for r in rows})} seeds x {len(cams)} cameras "
        "(box: quartiles, whiskers 5-95 %)",
        fontsize=9,
    )
    ax.grid(True, which="both", axis="y", alpha=0.3)
    fig.tight_layout()
    save(fig, path)


def nees(n: np.ndarray, n_crlb: np.ndarray, path: Path) -> None:
    """Histogram of the NEES (graph marginal, CRLB at the truth) against chi-square(6)."""
    from scipy.stats import chi2

    plt = _pyplot()

    fig, ax = plt.subplots(figsize=(6.5, 3.2), dpi=90)
    bins = np.linspace(0, 25, 41)
    ax.hist(np.minimum(n, 25), bins=bins, density=True, alpha=0.6, label="graph marginal")
    ax.hist(
        np.minimum(n_crlb, 25),
        bins=bins,
        density=True,
        histtype="step",
        lw=1.5,
        label="CRLB at the truth",
    )
    x = np.linspace(0, 25, 200)
    ax.plot(x, chi2.pdf(x, 6), "k-", lw=1.2, label="chi-square(6)")
    ax.set_xlabel("NEES (values > 25 in the last bin)")
    ax.set_ylabel("density")
    ax.legend(fontsize=8)
    ax.set_title(f"NEES of the joint graph, {len(n)} cameras", fontsize=9)
    fig.tight_layout()
    save(fig, path)


def robustness(plots: dict, methods: list[str], path: Path) -> None:
    """Median-to-p90 translation error against the fault level, one panel per fault.

    plots: fault -> (levels, {method: [(median, p90) per level]})."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 4, figsize=(12, 3.0), dpi=85)
    for ax, (fault, (levels, curves)) in zip(axes, plots.items(), strict=True):
        x = np.array(levels, dtype=float) * (1 if fault == "duplicate_id_prints" else 100)
        for m, style in zip(methods, ("o-", "s--", "^-"), strict=True):
            med = np.array([c[0] for c in curves[m]])
            p90 = np.array([c[1] for c in curves[m]])
            ax.plot(x, med, style, label=m, ms=4)
            ax.fill_between(x, med, p90, alpha=0.15)
        ax.set_yscale("log")
        ax.set_title(fault.replace("_", " "), fontsize=9)
        ax.set_xlabel("prints" if fault == "duplicate_id_prints" else "%")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("trans. error mm (median, to p90)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    save(fig, path)


def scaling(x: np.ndarray, fr: list[dict], g: list[dict], path: Path) -> None:
    """Time against frames (4 cameras) and against cameras (100 frames), with peak RSS."""
    plt = _pyplot()

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.3), dpi=90)
    for key, st in (("total_s", "ko-"), ("build", "s--"), ("solve", "^--"), ("marginals", "v--")):
        a1.plot(x, [r["best"][key] for r in fr], st, ms=4, label=key.replace("_s", ""))
    ref = np.array([r["best"]["total_s"] for r in fr])
    a1.plot(x, ref[-1] * x / x[-1], "k:", lw=1, label="linear")
    a1.set_xscale("log")
    a1.set_yscale("log")
    a1.set_xlabel("frames per camera (4 cameras)")
    a1.set_ylabel("seconds")
    a1.legend(fontsize=7)
    a1.grid(True, which="both", alpha=0.3)
    cr = sorted([r for r in g if r["frames"] == 100], key=lambda r: r["cameras"])
    xc = [r["cameras"] for r in cr]
    for key, st in (("total_s", "ko-"), ("build", "s--"), ("solve", "^--"), ("marginals", "v--")):
        a2.plot(xc, [r["best"][key] for r in cr], st, ms=4, label=key.replace("_s", ""))
    a2.set_xlabel("cameras (100 frames each)")
    a2.set_ylabel("seconds")
    a2.grid(True, alpha=0.3)
    a3 = a2.twinx()
    a3.plot(xc, [r["peak_rss_mb"] for r in cr], "r.:", label="peak RSS")
    a3.set_ylabel("peak RSS (MB)", color="r")
    fig.tight_layout()
    save(fig, path)
