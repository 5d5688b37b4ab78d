"""The report's tables and the numbers its text quotes, computed from the study data.

Every function takes the ``ReportData`` gathered by ``core.report.build``
(dataset tables read back from the Parquet files, SI units) and returns a
``Table`` of formatted cells, or adds to ``Facts``: each number the page
states in words is computed here, with its value, its unit and the text it is
printed as, so the test can recompute it from the datasets and find it.

Display units: lengths mm, angles rad, forces N, times ms or s.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core.diagnostics import EJECTION_TOL_N
from core.model import layout, qg2011
from core.model.design import (
    I_A, I_D, I_G, I_H, I_KP, I_KRHO, I_LP, I_PHI, I_TH10, I_TH20, I_TH30, I_TH40, I_THPC,
)
from core.checks import PAPER_WORKSPACE

MM = 1e3
#: The paper's timings (Sect. 3.3.2 and 3.3.3, Matlab): KSM per configuration [s],
#: QSM per step [s, upper bound], total QSM time per number of iterations [s].
PAPER_KSM_PER_CONFIGURATION = 10e-3
PAPER_QSM_PER_STEP = 0.3e-3
PAPER_QSM_TOTAL = {100: 30e-3, 1000: 0.20, 10_000: 2.0, 100_000: 20.0}
STATE_NAMES = ("no contact", "first contact", "both contacts")


# --------------------------------------------------------------------------
# Formatting and the facts the text quotes
# --------------------------------------------------------------------------
def fmt(value: float, spec: str) -> str:
    """``value`` formatted with ``spec`` ('.3f', '.2e', ...); 'n/a' for None/NaN; no '-0'."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    text = format(value, spec)
    return text[1:] if re.fullmatch(r"-0(\.0*)?(e[+-]?0+)?", text) else text


@dataclass
class Fact:
    """One number the page states: SI ``value``, display ``text`` (with unit), where it comes from."""

    value: float
    text: str
    unit: str
    source: str


@dataclass
class Facts:
    """The numbers the page quotes, by name (``facts.json`` beside the page)."""

    items: dict = field(default_factory=dict)

    def add(self, name: str, value, spec: str, unit: str = "", *, scale: float = 1.0,
            source: str = "") -> str:
        """Record ``value`` (SI) shown as ``fmt(value * scale, spec) unit``; return the text."""
        value = None if value is None else float(value)
        text = fmt(None if value is None else value * scale, spec) + (f" {unit}" if unit else "")
        self.items[name] = Fact(value, text, unit, source)
        return text

    def __getitem__(self, name: str) -> str:
        return self.items[name].text

    def as_dict(self) -> dict:
        return {k: {"value": f.value, "text": f.text, "unit": f.unit, "source": f.source}
                for k, f in self.items.items()}


@dataclass
class Table:
    """A table of formatted cells. ``flags[i]`` marks row i (e.g. a negative margin)."""

    title: str
    header: list[str]
    rows: list[list[str]]
    note: str = ""
    flags: list[bool] = field(default_factory=list)


def _col(df, name) -> np.ndarray:
    return np.asarray(df[name], dtype=float)


def stage(df, state: int) -> np.ndarray:
    """Mask of the rows in contact state ``state``."""
    return _col(df, "contact_state").astype(int) == state


def event_rows(df) -> list[int]:
    """Indices of the located contact events (is_event rows), in order."""
    return list(np.flatnonzero(_col(df, "is_event") == 1))


def first_row_in(df, state: int) -> int | None:
    """First row whose contact state is ``state`` (the event row itself when located)."""
    rows = np.flatnonzero(stage(df, state))
    return int(rows[0]) if rows.size else None


# --------------------------------------------------------------------------
# What each figure shows, in numbers
# --------------------------------------------------------------------------
def fig4_facts(facts: Facts, df, p: np.ndarray, name: str) -> None:
    """Fig. 4 (mechanism ``name``): the three stages of Sect. 3.3.2 measured on the sweep."""
    src = f"ksm_{name}.parquet"
    rho0, rho = _col(df, "rho0"), _col(df, "rho")
    th_p, th_q = _col(df, "theta_p"), _col(df, "theta_q")
    free, one, both = stage(df, 0), stage(df, 1), stage(df, 2)
    f = lambda key, *a, **k: facts.add(f"fig4.{key}", *a, source=src, **k)  # noqa: E731
    f("rho0_start", rho0[0], ".1f", "mm", scale=MM)
    f("rho0_stop", rho0[-1], ".1f", "mm", scale=MM)
    first, second = first_row_in(df, 1), first_row_in(df, 2)
    f("first_contact_rho0", None if first is None else rho0[first], ".3f", "mm", scale=MM)
    f("second_contact_rho0", None if second is None else rho0[second], ".3f", "mm", scale=MM)
    if free.any():
        f("free_max_rho_gap", np.max(np.abs(rho - rho0)[free]), ".1e", "mm", scale=MM)
        f("free_theta_p_from", th_p[free][0], ".4f", "rad")
        f("free_theta_p_to", th_p[free][-1], ".4f", "rad")
        f("free_theta_q_change", np.ptp(th_q[free]), ".1e", "rad")
        # "not lines": largest distance of th_p from the chord of the no-contact stage
        x, y = rho0[free], th_p[free]
        chord = y[0] + (y[-1] - y[0]) * (x - x[0]) / (x[-1] - x[0]) if x.size > 1 else y
        f("free_theta_p_off_chord", np.max(np.abs(y - chord)), ".4f", "rad")
    if one.any():
        f("first_theta_p_dev", np.max(np.abs(th_p[one] - p[I_THPC])), ".1e", "rad")
        f("first_theta_q_from", th_q[one][0], ".4f", "rad")
        f("first_theta_q_to", th_q[one][-1], ".4f", "rad")
        f("first_max_rho_gap", np.max(np.abs(rho - rho0)[one]), ".3f", "mm", scale=MM)
    if both.any():
        f("both_theta_p_change", np.ptp(th_p[both]), ".1e", "rad")
        f("both_theta_q_change", np.ptp(th_q[both]), ".1e", "rad")
        f("both_rho_change", np.ptp(rho[both]), ".3f", "mm", scale=MM)
        f("end_rho_gap", rho0[-1] - rho[-1], ".3f", "mm", scale=MM)
        f("end_actuator_force", -_col(df, "tau_rho")[-1], ".3f", "N")
        f("k_rho", p[I_KRHO], ".0f", "N/m")


def fig5_facts(facts: Facts, ksm: dict, designs: dict, diagnostics: dict) -> None:
    """Fig. 5: where each mechanism's path goes in the (th_p, th_q) plane."""
    any_p = next(iter(designs.values()))
    th_pc = any_p[I_THPC]
    th_qc = qg2011.second_contact_angle(th_pc, any_p)
    facts.add("fig5.theta_pc", th_pc, ".4f", "rad", source="config: atan2(y_pc, x_pc)")
    facts.add("fig5.theta_qc", th_qc, ".4f", "rad", source="config: th_qc(th_pc), reading R4")
    for name, df in ksm.items():
        src = f"ksm_{name}.parquet"
        f = lambda key, *a, **k: facts.add(f"fig5.{name}.{key}", *a, source=src, **k)  # noqa: E731
        th_p, th_q = _col(df, "theta_p"), _col(df, "theta_q")
        free = stage(df, 0)
        f("free_theta_q_change", np.ptp(th_q[free]) if free.any() else None, ".1e", "rad")
        f("free_theta_p_change", np.ptp(th_p[free]) if free.any() else None, ".4f", "rad")
        f("end_theta_p", th_p[-1], ".4f", "rad")
        f("end_theta_q", th_q[-1], ".4f", "rad")
        f("beyond_theta_pc", th_p.max() - th_pc, ".1e", "rad")
        f("distance_to_point", np.min(np.hypot(th_p - th_pc, th_q - th_qc)), ".1e", "rad")
        second = first_row_in(df, 2)
        f("second_contact_theta_p", None if second is None else th_p[second], ".4f", "rad")
        f("second_contact_theta_q", None if second is None else th_q[second], ".4f", "rad")
        d = diagnostics.get(name)
        if d is not None:
            facts.items[f"fig5.{name}.closing"] = Fact(None, d.closing_class or "n/a", "", src + " (core.diagnostics)")
            facts.items[f"fig5.{name}.second_first"] = Fact(
                float(d.second_phalanx_first), "yes" if d.second_phalanx_first else "no", "",
                src + " (core.diagnostics)")
            f("clearance", d.second_contact_clearance_rad, ".3f", "rad")


def fig6_facts(facts: Facts, qsm: dict, name: str, p: np.ndarray) -> None:
    """Fig. 6: the discrepancy of each QSM step, before the contacts and across the step
    where the QSM establishes each contact (end-of-step test, Sect. 3.3.1)."""
    finals = {}
    for step, df in sorted(qsm.items(), reverse=True):
        label = step_key(step)
        src = f"qsm_{name}_{label}.parquet"
        err = np.abs(_col(df, "err_theta_p"))
        free = _col(df, "ksm_contact_state").astype(int) == 0
        state = _col(df, "contact_state").astype(int)
        f = lambda key, *a, **k: facts.add(f"fig6.{label}.{key}", *a, source=src, **k)  # noqa: E731
        f("steps", len(df) - 1, ".0f")
        f("final", err[-1], ".2e", "rad")
        f("max", err.max(), ".2e", "rad")
        f("before_contact", err[free].max() if free.any() else None, ".2e", "rad")
        i = first_row_in(df, 1)
        if i is not None and i > 0:
            f("first_switch_rho0", _col(df, "rho0")[i], ".4f", "mm", scale=MM)
            f("first_switch_before", err[i - 1], ".2e", "rad")
            f("first_switch_after", err[i], ".2e", "rad")
            # the object is squeezed by about l_p (th_p - th_pc) in that step (Sect. 3.3.3)
            f("first_penetration", p[I_LP] * (_col(df, "theta_p")[i] - p[I_THPC]), ".2e", "mm", scale=MM)
        j = first_row_in(df, 2)
        if j is not None and j > 0:
            f("second_penetration", _col(df, "l_q")[j] * (_col(df, "theta_q")[j] - _col(df, "theta_qc")[j]),
              ".2e", "mm", scale=MM)
        finals[step] = err[-1]
    steps = sorted(finals)
    if len(steps) >= 2:
        ratios = [finals[b] / finals[a] for a, b in zip(steps[:-1], steps[1:])]
        facts.add("fig6.ratio_min", min(ratios), ".1f", source="final errors of consecutive steps")
        facts.add("fig6.ratio_max", max(ratios), ".1f", source="final errors of consecutive steps")
        step_ratio = [b / a for a, b in zip(steps[:-1], steps[1:])]
        facts.add("fig6.step_ratio", float(np.mean(step_ratio)), ".0f", source="config qsm.steps")


def step_key(step: float) -> str:
    """'0.2mm', '20um': the file-name label of a QSM step [m] (as core.study_plan names files)."""
    from core.study_plan import step_label
    return step_label(step)


# --------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------
def timing_table(data) -> Table:
    """Measured wall times next to the paper's (Matlab) figures."""
    rows, t = [], data.timings
    for name, info in t["ksm"].items():
        per = info["wall_s"] / info["rows"]
        rows.append([f"KSM sweep, mechanism ({name})", f"{info['rows']} configurations, "
                     f"{info['iterations']} Newton it.", fmt(info["wall_s"] * 1e3, ".2f") + " ms",
                     fmt(per * 1e3, ".4f") + " ms / configuration", "≈ 10 ms / configuration"])
    for step, info in sorted(t["qsm"].items(), reverse=True):
        label = step_key(step)
        n = info["iterations"]
        paper = PAPER_QSM_TOTAL.get(n)
        rows.append([f"QSM, Δρ0 = {label}", f"{n} iterations", fmt(info["wall_s"] * 1e3, ".2f") + " ms",
                     fmt(info["wall_s"] / n * 1e3, ".5f") + " ms / step",
                     (f"{_seconds(paper)} total" if paper else "-") + "; < 0.3 ms / step"])
    for step, info in sorted(t["qsm"].items(), reverse=True):
        label = step_key(step)
        pts = info["points"]
        rows.append([f"exact KSM at every QSM point, Δρ0 = {label}",
                     f"{pts} configurations, {info['reference_iterations']} Newton it. (warm-started)",
                     fmt(info["reference_wall_s"] * 1e3, ".2f") + " ms",
                     fmt(info["reference_wall_s"] / pts * 1e3, ".5f") + " ms / configuration",
                     "≈ 10 ms / configuration"])
    if t.get("cold_solve") is not None:
        c = t["cold_solve"]
        rows.append(["KSM, one configuration from the rest configuration, not warm-started (measured by the report)",
                     f"ρ0 = {c['rho0'] * MM:.1f} mm, {c['iterations']} Newton it.",
                     fmt(c["wall_s"] * 1e3, ".4f") + " ms", fmt(c["wall_s"] * 1e3, ".4f") + " ms / configuration",
                     "≈ 10 ms / configuration"])
    m = data.machine
    note = (f"Measured here on {m.get('cpu', '?')} ({m.get('cores', '?')} cores), {m.get('platform', '')}, "
            f"Python {m.get('python', '?')}, numpy {m.get('numpy', '?')}, numba {m.get('numba', '?')}; "
            "compiled kernels, warm (numba compilation excluded), wall-clock from the manifest. "
            "The paper's times are from its Matlab program (Sect. 3.3.2-3.3.3); it names no machine.")
    return Table("Timings: measured and the paper's", ["run", "size", "measured wall time", "per unit",
                                                       "paper (Matlab)"], rows, note)


def _seconds(s: float) -> str:
    return f"{s * 1e3:g} ms" if s < 1 else f"{s:g} s"


def events_table(data) -> Table:
    """Contact events (and the end of the sweep) per mechanism, with the contact forces."""
    rows = []
    for name, df in data.ksm.items():
        for i in event_rows(df) + [len(df) - 1]:
            what = "end of sweep" if i == len(df) - 1 else f"{STATE_NAMES[int(df['contact_state'].iloc[i])]} established"
            rows.append([f"({name})", what, fmt(_col(df, "rho0")[i] * MM, ".3f"),
                         fmt(_col(df, "theta_p")[i], ".4f"), fmt(_col(df, "theta_q")[i], ".4f"),
                         fmt(_col(df, "rho")[i] * MM, ".3f"),
                         *(fmt(_col(df, c)[i], ".4f") for c in ("f_tp", "f_np", "f_tq", "f_nq", "tau_rho"))])
    note = ("Exact KSM: each event is located by root finding on the contact condition and inserted as a row; "
            "at the event the object is not yet deformed, so its forces are zero. Forces in the frame of each "
            "phalanx (t, n), Eqs. (17, 19); f_n < 0 is compressive. τ_ρ = k_ρ (ρ - ρ0).")
    return Table("Contact events per mechanism",
                 ["mechanism", "event", "ρ0 [mm]", "θp [rad]", "θq [rad]", "ρ [mm]", "f_tp [N]", "f_np [N]",
                  "f_tq [N]", "f_nq [N]", "τ_ρ [N]"], rows, note)


def margins_table(data, tolerance: float = EJECTION_TOL_N) -> Table:
    """Ejection margins (Eq. 22) along each sweep: smallest value, where, flagged if negative."""
    rows, flags = [], []
    for name, df in data.ksm.items():
        rho0 = _col(df, "rho0")
        for contact in ("p", "q"):
            m = _col(df, f"margin_{contact}")
            ok = np.isfinite(m)
            if not ok.any():
                rows.append([f"({name})", contact, "never established", "-", "-", "-", "-"])
                flags.append(False)
                continue
            i = int(np.nanargmin(m))
            bad = ok & (m < -tolerance)
            where = _ranges(rho0[bad]) if bad.any() else "none"
            rows.append([f"({name})", contact, fmt(rho0[ok][0] * MM, ".3f"), fmt(m[i], ".3e"),
                         fmt(rho0[i] * MM, ".3f"), fmt(m[ok][-1], ".4f"), where])
            flags.append(bool(bad.any()))
    note = (f"margin_i = -f_ni [N] (Eq. 22): the compressive normal force contact i needs; a negative margin "
            f"means the contact would be lost (ejection). Margins within {tolerance:g} N of zero count as zero "
            "(at a located event the object is not yet deformed). Flagged rows have negative margins.")
    return Table("Ejection margins along the sweep",
                 ["mechanism", "contact", "established at ρ0 [mm]", "smallest margin [N]", "at ρ0 [mm]",
                  "at the end [N]", "ρ0 where negative [mm]"], rows, note, flags)


def _ranges(x: np.ndarray) -> str:
    """'21.6-22.0, 30.1' [mm] from sorted values [m] (consecutive grid points joined)."""
    if x.size == 0:
        return "none"
    return f"{x.min() * MM:.3f}..{x.max() * MM:.3f} ({x.size} rows)"


def computed_readings(data, facts: Facts) -> dict:
    """The tool's side of each erratum / reading, computed: id -> (printed, tool, check).

    Ids are those of docs/errata.md (E1..) and, for readings without an
    erratum, those of docs/reading.md (R1..). Values for the figures' mechanism."""
    from core.model.design import I_BETA

    name = data.figure_mechanism
    p, df = data.designs[name], data.ksm[name]
    out = {}
    lo, hi = qg2011.four_bar_workspace(p)
    alt = p.copy()
    alt[I_A], alt[I_D] = 0.054, 0.020
    alo, ahi = qg2011.four_bar_workspace(alt)
    out["E5"] = (f"{PAPER_WORKSPACE[0]} ≤ θ1 ≤ {PAPER_WORKSPACE[1]} rad",
                 f"{facts.add('paper.workspace_lo', lo, '.4f')} ≤ θ1 ≤ {facts.add('paper.workspace_hi', hi, '.4f')} rad, "
                 f"computed from a = √(h²+g²) = {p[I_A] * MM:.3f} mm, d = d1 + d2 = {p[I_D] * MM:g} mm",
                 f"the printed range follows from a = 54 mm, d = 20 mm: "
                 f"{facts.add('paper.workspace_alt_lo', alo, '.4f')}..{facts.add('paper.workspace_alt_hi', ahi, '.4f')} rad")
    closure = qg2011.four_bar(p[I_TH10], p)
    rest = (p[I_TH20], p[I_TH30], p[I_TH40])
    res = [facts.add(f"paper.closure_residual_{k}", r - c, "+.4f") for k, r, c in zip((2, 3, 4), rest, closure)]
    out["E6"] = (", ".join(f"{v:g}" for v in rest) + " rad",
                 "kept as the flexures' rest angles",
                 "the four-bar closes at θ10 with " + ", ".join(f"{v:.4f}" for v in closure)
                 + " rad: residual " + ", ".join(res) + " rad (they pre-stress mechanism (c))")
    u = data.units_check
    out["E7"] = ("all stiffnesses “in N.m⁻¹”", "torsional ones in N·mm/rad, linear ones in N/m",
                 "before the second contact |ρ - ρ0| stays below "
                 + facts.add("paper.units_gap_nmm", u.get("nmm"), ".3f", "mm", scale=MM)
                 + "; read as N·m/rad (torsional stiffnesses ×1000, computed by the report) it reaches "
                 + facts.add("paper.units_gap_nm", u.get("nm"), ".2f", "mm", scale=MM)
                 + ", against “ρ = ρ0 until the object is grasped”")
    out["E8"] = ("“k_p = 0, …, k_p = 10³”", f"k_ρ = {p[I_KRHO]:g} N/m (actuator)",
                 "the second k_p of the list is the actuator's stiffness")
    th_pc = p[I_THPC]
    th_qc = qg2011.second_contact_angle(th_pc, p)
    out["E2"] = ("θqc = atan2(y_qc - m s_p, x_qc - m c_p)",
                 f"the same minus θp (relative to the first phalanx): {facts.add('paper.theta_qc', th_qc, '.4f', 'rad')} at θpc",
                 f"the printed form gives the absolute direction, {facts.add('paper.theta_qc_printed', th_qc + th_pc, '.4f', 'rad')} at θpc")
    margins = np.concatenate([_col(d, c) for d in data.ksm.values() for c in ("margin_p", "margin_q")])
    negative = int(np.sum(margins < -EJECTION_TOL_N))
    out["E4"] = ("f_np ≥ 0, f_nq ≥ 0", "-f_ni ≥ 0 (compressive normal force): columns margin_p, margin_q",
                 "smallest margin over all mechanisms' sweeps "
                 + facts.add("paper.min_margin", np.nanmin(margins), ".1e", "N")
                 + f"; rows below -{EJECTION_TOL_N:g} N: {facts.add('paper.negative_margin_rows', negative, '.0f')}"
                 " (see the margins table)")
    rho_text = []
    beta_alt = p.copy()
    beta_alt[I_BETA] = math.pi - p[I_BETA]
    for a, b in zip(df["theta_p"], df["theta_1"]):
        rho_text.append(qg2011.actuator_length(a, b, beta_alt))
    ground = layout.actuator_ground(p)
    out["E9"] = ("ρ(θp, θ1), Eq. (14); Fig. 2b lost",
                 f"Eq. (14) as printed, drawn with the fixed end at l = {math.hypot(*ground) * MM:.2f} mm from O, polar "
                 f"angle 2α - γ, ({ground[0] * MM:.2f}, {ground[1] * MM:.2f}) mm, and the attachment on d's line, d1 "
                 "beyond its pivot: the drawn |attachment - fixed end| equals Eq. (14) within "
                 + facts.add("paper.layout_rho_dev", data.layout_rho_deviation, ".1e", "mm", scale=MM)
                 + " along the sweep",
                 "the layout drawn from the words is Eq. (14) with β → π - β: on this sweep's configurations it gives ρ = "
                 + facts.add("paper.text_layout_rho_min", min(rho_text), ".1f", "", scale=MM) + ".."
                 + facts.add("paper.text_layout_rho_max", max(rho_text), ".1f", "mm", scale=MM)
                 + ", not the 15-35 mm sweep")
    out["E13"] = ("a force k_p (ρ - ρ0) on the object", "τ_ρ = k_ρ (ρ - ρ0), column tau_rho",
                  f"at ρ0 = {_col(df, 'rho0')[-1] * MM:g} mm, τ_ρ = "
                  + facts.add("paper.end_tau_rho", _col(df, "tau_rho")[-1], ".3f", "N")
                  + f"; with k_p = {p[I_KP]:g} N·m/rad, k_p (ρ - ρ0) would be "
                  + fmt(p[I_KP] * (_col(df, "rho")[-1] - _col(df, "rho0")[-1]), ".3g") + " (not even a force)")
    out["E1"] = ("J = dλ/dψ", "J = dx/dψ (x = x_p, x_q of Eq. 16)",
                 "G = dλ/dψ is 3x2 and cannot multiply the four contact force components")
    second = first_row_in(df, 2)
    if second is not None:
        out["R5"] = ("l_q from θp^q (Sect. 3.2.3)",
                            f"l_q frozen at the second contact: {facts.add('paper.l_q', _col(df, 'l_q')[second], '.3f', 'mm', scale=MM)} "
                            f"at θp^q = {_col(df, 'theta_p')[second]:.4f} rad; l_p = {p[I_LP] * MM:.3f} mm",
                            "as the text says; Eq. (16) with constant l_q")
    out["R6"] = ("k_i ← k_c when established (Sect. 3.3.1, Eq. 19)",
                        "isotropic spring anchored at the contact point, f = -k_c (x - x_c), zero before",
                        "established when θp ≥ θpc, then θq ≥ θqc(θp)")
    out["Sect. 3.3.1"] = ("contact tested at the end of each step (Sect. 3.3.1)",
                        "KSM: each event located by root finding and inserted as a row; QSM: the paper's end-of-step test",
                        "Fig. 6 shows the QSM's error from it; the KSM reference is exact")
    out["R9"] = ("n = 30 mm among the link lengths (Sect. 3.1)",
                        f"drawing only: the second phalanx is drawn {data.distal_length * MM:g} mm long",
                        "n appears in no equation")
    j = layout.joint_positions(float(df["theta_p"].iloc[0]), float(df["theta_1"].iloc[0]), p)
    b_vec, axis = j["b_c"] - j["distal"], j["tip"] - j["distal"]
    angle_b = math.degrees(math.acos(float(b_vec @ axis) / (np.hypot(*b_vec) * np.hypot(*axis))))
    out["R12 (φ)"] = (f"φ = {math.degrees(p[I_PHI]):.1f} deg (Sect. 3.1), θq = θ2 + φ - π",
                             "θq = θ2 + φ - π as printed; the drawn angle between b and the second phalanx's axis is "
                             + facts.add("paper.angle_b_axis", angle_b, ".1f", "deg"),
                             f"not φ, because link a is tilted by atan(g/h) = {math.degrees(math.atan2(p[I_G], p[I_H])):.1f} deg")
    return out


def paper_vs_tool_table(data, facts: Facts, errata: list[dict]) -> Table:
    """Every erratum of docs/errata.md and every reading the tool applies: the printed
    text beside the tool's, with a computed check where one exists."""
    computed = computed_readings(data, facts)
    rows, seen = [], set()
    for e in errata:
        if e["id"] in computed:
            printed, tool, check = computed[e["id"]]
            rows.append([e["id"], e["where"], printed, tool, f"{e['kind']}: {check}"])
            seen.add(e["id"])
        else:
            rows.append([e["id"], e["where"], e["printed"], e["code"],
                         f"{e['kind']} (derivation and test in docs/errata.md)"])
    for key, (printed, tool, check) in computed.items():
        if key not in seen:
            rows.append([key, "", printed, tool, check])
    note = ("Ids E1.. are the entries of docs/errata.md (each with its derivation, evidence and test); "
            "R1.. are the readings of docs/reading.md, the project's reading of the paper (doi:10.5194/ms-2-73-2011). "
            f"Values computed for mechanism ({data.figure_mechanism}) of the config.")
    return Table("Paper vs tool: every erratum and reading applied",
                 ["#", "where", "paper prints", "tool uses", "kind / computed check"], rows, note)


# --------------------------------------------------------------------------
# docs/errata.md
# --------------------------------------------------------------------------
def read_errata(path: Path) -> list[dict]:
    """The summary table of docs/errata.md: one dict per row with id, where, printed,
    code (what the code uses) and kind. An absent file gives no entries."""
    if not path.is_file():
        return []
    entries = []
    for line in path.read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.lstrip().startswith("|") and len(cells) == 5 and re.fullmatch(r"E\d+", cells[0]):
            entries.append(dict(zip(("id", "where", "printed", "code", "kind"), cells)))
    return entries


# --------------------------------------------------------------------------
# Beyond the paper: QSM variants, design diagnostics, design maps
# --------------------------------------------------------------------------
#: Issue 6's target for event + corrector at the coarsest step: th_p error below this [rad]
#: over the whole sweep, at most VARIANT_TARGET_COST times the paper-QSM cost per step.
VARIANT_TARGET_ERROR = 1e-6
VARIANT_TARGET_COST = 3.0
TARGET_VARIANT = "event+corrector"


def variant_facts(facts: Facts, records: list, name: str, provenance: dict) -> None:
    """The QSM variant study (``variants_<name>.parquet``): each variant's fitted order,
    and event + corrector at the largest step against the paper's QSM (error, cost)."""
    from core.variant_study import fitted_orders

    src = f"variants_{name}.parquet"
    for variant, order in fitted_orders(records).items():
        facts.add(f"variants.{variant}.order", order, ".2f", source=src + " (fitted_order_theta_p)")
    steps = sorted({r["step_m"] for r in records})
    facts.add("variants.count", len({r["variant"] for r in records}), ".0f", source=src)
    facts.add("variants.finest_step", steps[0], ".1f", "µm", scale=1e6, source=src)
    facts.add("variants.finest_steps", max(r["steps"] for r in records), ".0f", source=src)
    facts.add("variants.study_s", provenance.get("timings", {}).get("study_s"), ".1f", "s",
              source=src + " provenance (measured)")
    at = {(r["variant"], r["step_m"]): r for r in records}
    big = steps[-1]
    ec, paper = at.get((TARGET_VARIANT, big)), at.get(("paper", big))
    if ec is None or paper is None:
        return
    k = "variants.target."
    facts.add(k + "step", big, ".1f", "mm", scale=MM, source=src)
    facts.add(k + "steps", ec["steps"], ".0f", source=src)
    facts.add(k + "max_error", ec["max_error_theta_p_rad"], ".2e", "rad", source=src)
    facts.add(k + "end_error", ec["end_error_theta_p_rad"], ".2e", "rad", source=src)
    facts.add(k + "paper_max_error", paper["max_error_theta_p_rad"], ".2e", "rad", source=src)
    facts.add(k + "cost_ratio", ec["cost_ratio_to_paper"], ".2f", source=src + " provenance (measured)")
    facts.add(k + "wall", ec["wall_time_s"], ".3f", "ms", scale=1e3, source=src + " provenance (measured)")
    facts.add(k + "paper_wall", paper["wall_time_s"], ".3f", "ms", scale=1e3,
              source=src + " provenance (measured)")
    met = (ec["max_error_theta_p_rad"] < VARIANT_TARGET_ERROR
           and ec["cost_ratio_to_paper"] is not None and ec["cost_ratio_to_paper"] <= VARIANT_TARGET_COST)
    facts.items[k + "met"] = Fact(float(met), "met" if met else "not met", "", src)


def variants_table(data) -> Table:
    """One row per (variant, step) of ``variants_<m>.parquet``, with its measured wall time."""
    from core.variant_study import by_variant, fitted_orders

    records = data.variant_records
    orders = fitted_orders(records)
    rows = []
    for variant, mine in by_variant(records).items():
        for r in mine:
            ratio = r["cost_ratio_to_paper"]
            rows.append([variant, step_key(r["step_m"]), str(r["steps"]), str(r["events"]),
                         fmt(r["max_error_theta_p_rad"], ".3e"), fmt(r["end_error_theta_p_rad"], ".3e"),
                         fmt(r["max_error_theta_q_rad"], ".3e"), str(r["newton_iterations"]),
                         fmt(r["wall_time_s"] * 1e3, ".3f"), str(r["repeats"]),
                         fmt(r["time_per_step_s"] * 1e6, ".3f"), fmt(ratio, ".2f"), fmt(orders[variant], ".2f")])
    note = (f"Errors against the exact KSM at the grid points (events located), mechanism "
            f"({data.figure_mechanism}). Wall time: the compiled stepping loop of one run, from the same "
            f"KSM start, median of the timed runs (compilation excluded); the per-run "
            "datasets' manifest times also include the derived columns. × paper: cost per step relative "
            "to the paper's QSM at the same step. Order: least-squares slope of log(max error) against "
            "log(step) over the errors above 1e-8 rad (the KSM reference's own accuracy); n/a when "
            "fewer than two are above it.")
    return Table("QSM variants against the exact KSM",
                 ["variant", "Δρ0", "steps", "events", "max |Δθp| [rad]", "end |Δθp| [rad]",
                  "max |Δθq| [rad]", "corrector it.", "wall time [ms]", "timed runs", "per step [µs]", "× paper",
                  "fitted order"], rows, note)


def diagnostics_of(data) -> dict:
    """mechanism -> design diagnostics as stored in ksm_<m>.parquet (``finger.diagnostics``),
    or, for a dataset written without them, computed from it (``data.diagnostics``)."""
    return {m: data.stored_diagnostics.get(m) or data.diagnostics[m].as_dict() for m in data.ksm}


def diagnostics_table(data) -> Table:
    """Design diagnostics (``core.diagnostics``) of each mechanism's exact KSM sweep."""
    rows, flags = [], []
    for name, d in diagnostics_of(data).items():
        def mm(key):
            return fmt(None if d[key] is None else d[key] * MM, ".3f")
        second = mm("second_phalanx_first_rho0_m") if d["second_phalanx_first"] else "no"
        lost = (f"{d['ejection_contact']} at {mm('ejection_rho0_m')}" if d["ejected"] else "none")
        exit_ = (f"leaves at ρ0 = {mm('workspace_exit_rho0_m')}" if d["workspace_exit"]
                 else f"inside (margin {fmt(d['workspace_margin_rad'], '.4f')})")
        rows.append([f"({name})", d["closing_class"] or "n/a",
                     fmt(d["theta_q_change_before_first_contact_rad"], ".3e"),
                     fmt(d["theta_p_change_before_first_contact_rad"], ".4f"), second,
                     mm("first_contact_rho0_m"), mm("second_contact_rho0_m"),
                     f"{fmt(d['min_margin_p_N'], '.3e')} at {mm('min_margin_p_rho0_m')}",
                     f"{fmt(d['min_margin_q_N'], '.3e')} at {mm('min_margin_q_rho0_m')}", lost,
                     fmt(d["grasp_f_np_N"], ".4f"), fmt(d["grasp_f_nq_N"], ".4f"),
                     fmt(d["grasp_actuator_force_N"], ".4f"), exit_])
        flags.append(bool(d["ejected"] or d["workspace_exit"] or d["second_phalanx_first"]))
    note = (f"From the exact KSM sweep of each mechanism (core.diagnostics; stored in each ksm_<m>.parquet "
            f"as finger.diagnostics and in manifest.json). Closing: sequential when θq changes by less than "
            f"{_tol('closing_tolerance_rad', data)} rad before the first contact, simultaneous when "
            f"|Δθq| ≥ {_tol('simultaneous_ratio', data)} |Δθp|, coupled in between. Second phalanx first: "
            "θq ≥ θqc(θp) reached on the no-contact path (ρ0 [mm] where it happens). Margins −f_n [N] "
            "(Eq. 22) at ρ0 [mm]; grasp forces at the end of the sweep (f_n < 0 compressive), τ_ρ = k_ρ (ρ − ρ0). "
            "Workspace: th_1 against the four-bar's range [rad]. Flagged rows eject, leave the workspace or "
            "touch with the second phalanx first.")
    return Table("Design diagnostics per mechanism",
                 ["mechanism", "closing", "Δθq before 1st contact [rad]", "Δθp [rad]",
                  "2nd phalanx first at ρ0 [mm]", "1st contact ρ0 [mm]", "2nd contact ρ0 [mm]",
                  "min margin p [N] at ρ0 [mm]", "min margin q [N] at ρ0 [mm]", "contact lost",
                  "end f_np [N]", "end f_nq [N]", "end τ_ρ [N]", "four-bar workspace"], rows, note, flags)


def _tol(key: str, data) -> str:
    values = {d[key] for d in diagnostics_of(data).values()}
    return "/".join(f"{v:g}" for v in sorted(values))


def design_map_facts(facts: Facts, mapdata) -> None:
    """What the design map shows: its grid, how many designs close in each class, and the
    ranges of the grasp force and the first-contact rho0 (``design_map/part-*.parquet``)."""
    from core.design_map import CLOSING_CLASSES

    src = "design_map/part-*.parquet"
    f = mapdata.frame
    failed = f["failure"].notna()
    facts.add("map.designs", len(f), ".0f", source=src)
    facts.add("map.expected", int(np.prod(mapdata.shape)), ".0f", source=src + " (grid spec)")
    facts.add("map.failed", int(failed.sum()), ".0f", source=src)
    for k, axis in enumerate(mapdata.axes):
        unit = {"m": "mm", "N*m/rad": "N·mm/rad"}.get(axis.unit, axis.unit)
        facts.add(f"map.axis{k}.from", float(axis.shown(axis.values.min())), ".4g", unit, source=src)
        facts.add(f"map.axis{k}.to", float(axis.shown(axis.values.max())), ".4g", unit, source=src)
        facts.add(f"map.axis{k}.n", axis.values.size, ".0f", source=src)
    for c in CLOSING_CLASSES:
        facts.add(f"map.class.{c}", int(((f["closing_class"] == c) & ~failed).sum()), ".0f", source=src)
    grasp = -(f["grasp_f_np_N"].astype(float).fillna(0.0) + f["grasp_f_nq_N"].astype(float).fillna(0.0))
    grasp = grasp[~failed]
    first = f["first_contact_rho0_m"].astype(float)[~failed].dropna()
    facts.add("map.grasp_min", grasp.min() if len(grasp) else None, ".3f", "N", source=src)
    facts.add("map.grasp_max", grasp.max() if len(grasp) else None, ".3f", "N", source=src)
    facts.add("map.first_min", first.min() if len(first) else None, ".3f", "mm", scale=MM, source=src)
    facts.add("map.first_max", first.max() if len(first) else None, ".3f", "mm", scale=MM, source=src)
    facts.add("map.no_contact", int((f["first_contact_rho0_m"].isna() & ~failed).sum()), ".0f", source=src)
    facts.add("map.second_first", int((f["second_phalanx_first"].astype(bool) & ~failed).sum()), ".0f",
              source=src)


# --------------------------------------------------------------------------
# Against MuJoCo (``core.report.validation``)
# --------------------------------------------------------------------------
def validation_table(facts: Facts, validation: dict, display: dict) -> Table:
    """Largest MuJoCo - KSM differences per mechanism (``validate_<m>.parquet``), each cell a fact
    ``validate.<m>.<what>``; ``display``: command column -> (symbol, unit, factor from SI)."""
    rows = []
    for m, v in validation.items():
        df = v.table
        sym, unit, f = display[v.command]
        du = [abs(e["mujoco"] - e["ksm"]) for e in v.events if e["mujoco"] is not None and e["ksm"] is not None]
        missing = sum(e["mujoco"] is None or e["ksm"] is None for e in v.events)
        src = v.file
        key = f"validate.{m}"
        rel_dV = _col(df, "rel_dV")
        rows.append([
            m, str(len(df)),
            facts.add(f"{key}.dq", _col(df, "max_abs_dq_rad").max(), ".1e", source=src),
            facts.add(f"{key}.df", _col(df, "max_abs_df_N").max(), ".1e", source=src),
            facts.add(f"{key}.dV", np.nanmax(rel_dV) if np.any(np.isfinite(rel_dV)) else None, ".1e",
                      source=src),
            facts.add(f"{key}.gap", _col(df, "loop_gap_m").max(), ".1e", scale=MM, source=src),
            facts.add(f"{key}.dK", _col(df, "max_rel_dK").max(), ".1e", source=src),
            f"{len(v.events)}" + (f" ({missing} unpaired)" if missing else ""),
            facts.add(f"{key}.du", max(du) if du else None, ".1e", scale=f, source=src),
            "yes" if (df["contact_state"] == df["mujoco_contact_state"]).all() else "NO",
        ])
    v0 = next(iter(validation.values()))
    sym, unit, _ = display[v0.command]
    note = ("Maxima over the grid points of each file. Δq: the tree joints' angles; Δf: the contact forces "
            "(f_t, f_n) in the phalanx frames; ΔV/V: MuJoCo's mj_energyPos (less a torque actuator's −τ a) "
            "against the tool's V where V is above rounding; loop gap: MuJoCo's cut-joint sites apart; ΔK_M: "
            "relative to max |K_M| (MuJoCo's from a central difference of its forces); events: each KSM "
            "event paired with MuJoCo's (same contact, same change), |Δ| of their commands; states: the "
            "contact states at every grid point agree.")
    return Table("MuJoCo against the KSM: largest differences per mechanism",
                 ["mechanism", "points", "max |Δq| [rad]", "max |Δf| [N]", "max |ΔV|/V", "max loop gap [mm]",
                  "max |ΔK_M| (rel.)", "events", f"max |Δ{sym}| of events [{unit}]", "same contact states"],
                 rows, note)
