"""Energy and power reports: one run's counters under several profiles, side by side.

The library behind ``hwsim report`` and ``hwsim profiles``: :func:`build_reports` prices a
counters file, :func:`format_reports` renders the result as a text table, CSV, JSON or
Markdown, :func:`plot_reports` draws the breakdown, :func:`format_profiles` lists the
shipped profiles with their sources.
"""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path
from typing import Sequence

from .energy import COMPONENTS, EnergyReport, RunCounters, builtin_profiles, energy_report, load_profile, spike_line
from .errors import ParameterError
from .io import atomic_path, dumps_json

__all__ = ["FORMATS", "build_reports", "format_reports", "plot_reports", "format_profiles", "report_rows"]

FORMATS = ("table", "csv", "json", "markdown")

# published per-event anchors printed beside the profiles (docs/design.md#energy-ledger)
ANCHORS = (
    ("Loihi synaptic op (Davies et al. 2018)", 23.6e-12),
    ("TrueNorth synaptic event (Merolla et al. 2014)", 26e-12),
)


def build_reports(counters: RunCounters, profiles: Sequence[str] | None = None,
                  source: str = "counters") -> list[EnergyReport]:
    """Price ``counters`` under each profile (names or .toml paths; all shipped ones if None).

    A report whose average power is not finite (a duration too short for its energy) is an
    error naming ``source``'s ``duration_s``: a report prices what it was asked to, or nothing.
    """
    names = list(dict.fromkeys(profiles)) if profiles else builtin_profiles()
    loaded = [load_profile(n) for n in names]  # every name checked before any work
    reports = [energy_report(counters, p) for p in loaded]
    for r in reports:
        if not math.isfinite(r.average_power_w):
            raise ParameterError(f"{source}: duration_s = {counters.duration_s!r} s: the average power under "
                                 f"profile {r.profile!r} ({r.total_energy_j:.3g} J over it) is not a finite number")
    return reports


def report_rows(reports: Sequence[EnergyReport]) -> list[tuple[str, str, list[float]]]:
    """(quantity, unit, one value per report) rows, in the order they are printed."""
    rows = [(f"{c}", "J", [r.components_j[c] for r in reports]) for c in COMPONENTS]
    rows += [
        ("total_energy", "J", [r.total_energy_j for r in reports]),
        ("average_power", "W", [r.average_power_w for r in reports]),
        ("energy_per_spike", "J", [r.energy_per_spike_j for r in reports]),
        ("energy_per_synaptic_event", "J", [r.energy_per_synaptic_event_j for r in reports]),
        ("synaptic_read_energy_per_event", "J", [r.synaptic_read_energy_per_event_j for r in reports]),
    ]
    return rows


_PREFIXES = ((1e0, ""), (1e-3, "m"), (1e-6, "u"), (1e-9, "n"), (1e-12, "p"), (1e-15, "f"), (1e-18, "a"))


def _eng(x: float, unit: str) -> str:
    """3 significant digits with an SI prefix (``12.3 pJ``)."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "n/a"
    if x == 0:
        return f"0 {unit}"
    a = abs(x)
    if a >= 1e3:
        return f"{x:.3g} {unit}"
    for scale, prefix in _PREFIXES:
        if a >= scale * 0.9995:
            return f"{x / scale:.3g} {prefix}{unit}"
    return f"{x:.3g} {unit}"


def format_reports(reports: Sequence[EnergyReport], fmt: str = "table", counters_name: str = "",
                   counters: RunCounters | None = None) -> str:
    """Render reports side by side; ``fmt`` is one of :data:`FORMATS`."""
    if fmt not in FORMATS:
        raise ParameterError(f"unknown format {fmt!r} (choose from {', '.join(FORMATS)})")
    if not reports:
        raise ParameterError("no profiles to report")
    names = [r.profile for r in reports]
    rows = report_rows(reports)
    duration = reports[0].duration_s
    first = reports[0]
    if fmt == "json":
        doc = {"counters": counters_name, "duration_s": duration,
               "spikes": first.spikes, "row_reads": first.row_reads,
               "spikes_unseen_fraction": first.to_dict()["spikes_unseen_fraction"],
               "synaptic_events": first.synaptic_events,
               "profiles": {r.profile: r.to_dict() for r in reports},
               "anchors_j_per_synaptic_event": {name: v for name, v in ANCHORS}}
        return dumps_json(doc, "report", indent=1) + "\n"
    if fmt == "csv":
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["quantity", "unit", *names])
        w.writerow(["duration", "s", *[repr(r.duration_s) for r in reports]])
        counts = (("spikes", "" if first.spikes is None else str(first.spikes)), ("row_reads", str(first.row_reads)))
        for q, v in counts:
            w.writerow([q, "1", *[v] * len(reports)])
        for q, unit, vals in rows:
            w.writerow([q, unit, *["" if math.isnan(v) else repr(float(v)) for v in vals]])
        return buf.getvalue()
    head = [f"counters: {counters_name}" if counters_name else "counters",
            f"duration {_eng(duration, 's')}, {spike_line(first.spikes, first.row_reads)}, "
            f"{first.synaptic_events} synaptic events"]
    if counters is not None:
        head[-1] += (f", {len(counters.networks)} network(s), "
                     f"{int(counters.total('n_tiles'))} tiles")
    table = [["", *names]] + [[q.replace("_", " ") + f" [{u}]", *[_eng(v, u) for v in vals]]
                              for q, u, vals in rows]
    anchors = "; ".join(f"{name}: {_eng(v, 'J')}" for name, v in ANCHORS)
    if fmt == "markdown":
        lines = [f"{head[0]}; {head[1]}", "", "| " + " | ".join(["quantity", *names]) + " |",
                 "|" + "---|" * (len(names) + 1)]
        lines += ["| " + " | ".join(row) + " |" for row in table[1:]]
        lines += ["", f"Published anchors per synaptic event: {anchors}."]
        return "\n".join(lines) + "\n"
    widths = [max(len(row[k]) for row in table) for k in range(len(table[0]))]
    out = head + [""]
    for i, row in enumerate(table):
        out.append("  ".join(cell.ljust(widths[0]) if k == 0 else cell.rjust(widths[k])
                             for k, cell in enumerate(row)).rstrip())
        if i == len(COMPONENTS):
            out.append("-" * (sum(widths) + 2 * (len(widths) - 1)))
    out += ["", f"published anchors per synaptic event: {anchors}"]
    return "\n".join(out) + "\n"


def plot_reports(reports: Sequence[EnergyReport], path: str | os.PathLike, title: str = "") -> Path:
    """Bar chart of the energy components per profile (log scale), written atomically as PNG."""
    p = Path(path)
    if p.suffix.lower() != ".png":
        raise ParameterError(f"{p}: the plot is written as PNG; give a file name ending in .png")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    comps = list(COMPONENTS)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    width = 0.8 / len(reports)
    x = np.arange(len(comps))
    for k, r in enumerate(reports):
        vals = np.array([r.components_j[c] for c in comps])
        ax.bar(x + (k - (len(reports) - 1) / 2) * width, np.where(vals > 0, vals, np.nan), width,
               label=f"{r.profile} (total {_eng(r.total_energy_j, 'J')}, {_eng(r.average_power_w, 'W')})")
    ax.set_xticks(x, [c.replace("_", " ") for c in comps])
    ax.set_yscale("log")
    ax.set_ylabel("energy over the run [J]")
    ax.set_title(title or f"energy breakdown, {_eng(reports[0].duration_s, 's')} run")
    ax.legend(fontsize=8)
    ax.grid(axis="y", which="both", alpha=0.3)
    fig.tight_layout()
    try:
        with atomic_path(p) as tmp:
            fig.savefig(tmp, dpi=120)
    finally:
        plt.close(fig)
    return p


def format_profiles() -> str:
    """The shipped profiles, one block each: name, kind, description, sources."""
    lines = []
    for name in builtin_profiles():
        pr = load_profile(name)
        lines.append(f"{pr.name}  [{pr.kind}]")
        lines.append(f"    {pr.description}")
        lines += [f"    source: {s}" for s in pr.sources]
    lines.append("")
    lines.append("use: hwsim report --counters FILE.json --profile NAME [--profile NAME ...]; "
                 "a path to your own .toml works as a NAME")
    return "\n".join(lines) + "\n"

