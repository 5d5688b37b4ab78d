"""The report's HTML page: which figures it shows, their captions (every number from
``tables.Facts``), the tables and the one offline ``index.html`` (``render_html``).
"""
from __future__ import annotations

import html
from pathlib import Path

from core.config import StudyConfig
from core.model.design import I_THPC
from core.report import validation
from core.report.data import ReportData, has_design_map

#: Figures of every page: stem -> title (in page order; each has a .png and a .svg).
FIGURES = {
    "fig4": "Fig. 4",
    "fig5": "Fig. 5",
    "fig6": "Fig. 6",
    "finger": "The finger drawn",
    "margins": "Ejection margins",
}
#: Figures of the QSM variants, when the config's ``report.variants`` lists any.
VARIANT_FIGURES = {
    "variants_step": "QSM variants: error against step",
    "variants_time": "QSM variants: error against wall time",
}
#: Figure of a design map, when ``DIR/design_map/`` holds one.
DESIGN_MAP_FIGURES = {"design_map": "Design map"}
#: What the paper says about each of its mechanisms of Fig. 5 (Sect. 3.3.2).
PAPER_SAYS = {
    "a": "closes one phalanx at a time; the configuration is set at (θpc, θqc)",
    "b": "follows (a), then enters the dark area by squeezing the compliant object",
    "c": "close to (a), but the first section is not exactly horizontal (slight coupling)",
    "d": "both phalanges close together: the second phalanx may touch first or poke the object",
}
#: Report stages after the data are gathered (for a progress bar's total), without the
#: optional figures (``report_stages`` adds them).
REPORT_STAGES = ("read datasets", "checks", *FIGURES, "grasp.gif", "figures.pdf", "index.html")


def page_figures(config: StudyConfig, out_dir: Path) -> dict[str, str]:
    """Every figure the page of ``config`` built in ``out_dir`` has: stem -> title."""
    figures = dict(FIGURES)
    if config.report_variants:
        figures.update(VARIANT_FIGURES)
    if has_design_map(out_dir):
        figures.update(DESIGN_MAP_FIGURES)
    figures.update(validation.page_figure(out_dir, config.mechanisms, config.sha256))
    return figures


def report_stages(config: StudyConfig, out_dir: Path) -> tuple[str, ...]:
    """The progress labels after the data are gathered, optional figures included."""
    return ("read datasets", "checks", *page_figures(config, out_dir), "grasp.gif",
            "figures.pdf", "index.html")


CSS = """
body { font-family: system-ui, -apple-system, 'Segoe UI', sans-serif; max-width: 1150px; margin: 2em auto;
       padding: 0 1em; color: #222; line-height: 1.45; }
h1 { font-size: 1.6em; } h2 { margin-top: 2em; border-bottom: 1px solid #ccc; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { font-size: 0.92em; color: #333; }
table { border-collapse: collapse; font-size: 0.85em; margin: 0.6em 0; }
th, td { border: 1px solid #ccc; padding: 3px 6px; text-align: left; vertical-align: top; }
th { background: #f3f3f3; } tr.flag td { background: #fde2e2; }
.note { font-size: 0.85em; color: #555; } code { font-size: 0.9em; }
"""


def _e(text) -> str:
    return html.escape(str(text), quote=True)


def _figure(stem: str, caption: str, alt: str, files: dict) -> str:
    links = " ".join(f'<a href="{_e(f)}">{_e(f.rsplit(".", 1)[1].upper())}</a>' for f in files[stem])
    return (f'<figure id="{stem}"><img src="{_e(stem)}.png" alt="{_e(alt)}">'
            f"<figcaption>{caption} <span class=\"note\">[{links}]</span></figcaption></figure>")


def _table(t) -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in t.header)
    body = []
    for i, row in enumerate(t.rows):
        cls = ' class="flag"' if t.flags and t.flags[i] else ""
        body.append(f"<tr{cls}>" + "".join(f"<td>{_e(c)}</td>" for c in row) + "</tr>")
    note = f'<p class="note">{_e(t.note)}</p>' if t.note else ""
    return f"<h3>{_e(t.title)}</h3><table><tr>{head}</tr>{''.join(body)}</table>{note}"


def _has(facts, key) -> bool:
    return key in facts.items and facts.items[key].text != "n/a"


def fig4_text(facts, data) -> str:
    """What Fig. 4 shows, in computed numbers."""
    f, name = facts, data.figure_mechanism
    p = data.designs[name]
    parts = [f"Mechanism ({_e(name)}), ρ0 from {f['fig4.rho0_start']} to {f['fig4.rho0_stop']}, exact KSM. "]
    if _has(f, "fig4.free_max_rho_gap"):
        parts.append(
            f"<b>No contact</b> (white, until ρ0 = {f['fig4.first_contact_rho0']}): ρ = ρ0 within "
            f"{f['fig4.free_max_rho_gap']}; θp closes from {f['fig4.free_theta_p_from']} to "
            f"{f['fig4.free_theta_p_to']} while θq changes by {f['fig4.free_theta_q_change']}. "
            f"The curve is not a line: θp departs from its chord by up to {f['fig4.free_theta_p_off_chord']}. ")
    if _has(f, "fig4.first_theta_p_dev"):
        parts.append(
            f"<b>First contact</b> (pale grey, from ρ0 = {f['fig4.first_contact_rho0']}): θp stays within "
            f"{f['fig4.first_theta_p_dev']} of θpc = {p[I_THPC]:.4f} rad while θq closes from "
            f"{f['fig4.first_theta_q_from']} to {f['fig4.first_theta_q_to']}; |ρ - ρ0| stays below "
            f"{f['fig4.first_max_rho_gap']}. ")
    if _has(f, "fig4.both_theta_p_change"):
        parts.append(
            f"<b>Both contacts</b> (dark grey, from ρ0 = {f['fig4.second_contact_rho0']}): the configuration is "
            f"set (θp changes by {f['fig4.both_theta_p_change']}, θq by {f['fig4.both_theta_q_change']}, "
            f"ρ by {f['fig4.both_rho_change']}); at the end ρ0 - ρ = {f['fig4.end_rho_gap']} and the actuator "
            f"pushes with k_ρ (ρ0 - ρ) = {f['fig4.end_actuator_force']} (k_ρ = {f['fig4.k_rho']}). ")
    parts.append("The paper describes the same three stages (Sect. 3.3.2). Contact events (vertical lines) are "
                 "located exactly and inserted as rows. Angles in rad, lengths in mm.")
    return "".join(parts)


def fig5_text(facts, data) -> str:
    """What Fig. 5 shows: one sentence per mechanism, with what the paper says of it."""
    f = facts
    items = []
    for m, mech in data.config.mechanisms.items():
        k = f"fig5.{m}."
        said = f" <i>Paper: {_e(PAPER_SAYS[m])}.</i>" if m in PAPER_SAYS else ""
        items.append(
            f"<li><b>({_e(m)})</b> {_e(mech.description)}: before the first contact θq changes by "
            f"{f[k + 'free_theta_q_change']} while θp changes by {f[k + 'free_theta_p_change']} "
            f"(closing: {_e(f[k + 'closing'])}; second phalanx reaches the object first: {_e(f[k + 'second_first'])}, "
            f"smallest clearance θqc - θq before the first contact {f[k + 'clearance']}); "
            f"the second contact is established at ({f[k + 'second_contact_theta_p']}, {f[k + 'second_contact_theta_q']}); "
            f"the path ends at ({f[k + 'end_theta_p']}, {f[k + 'end_theta_q']}), reaching {f[k + 'beyond_theta_pc']} "
            f"beyond θpc, and passes within {f[k + 'distance_to_point']} of the point.{said}</li>")
    return (f"The areas are computed from the contact conditions of Sect. 3.3.1 on a grid (θp ≥ θpc; "
            f"θq ≥ θqc(θp), reading R4): white no contact, pale grey first contact, dark grey both. "
            f"The point (θpc, θqc) = ({f['fig5.theta_pc']}, {f['fig5.theta_qc']}). θq is relative to the first "
            f"phalanx. The inset zooms on the point.<ul>{''.join(items)}</ul>")


def fig6_text(facts, data) -> str:
    """What Fig. 6 shows: the QSM error per step, before and at the contacts."""
    f, name = facts, data.figure_mechanism
    from core.report.tables import step_key
    items = []
    for step in sorted(data.qsm, reverse=True):
        k = f"fig6.{step_key(step)}."
        switch = ""
        if _has(f, k + "first_switch_rho0"):
            switch = (f"; the QSM establishes the first contact at ρ0 = {f[k + 'first_switch_rho0']}, where the error "
                      f"goes from {f[k + 'first_switch_before']} to {f[k + 'first_switch_after']} and the finger enters "
                      f"the object by l_p (θp - θpc) = {f[k + 'first_penetration']}")
        if _has(f, k + "second_penetration"):
            switch += f"; at the second contact by l_q (θq - θqc) = {f[k + 'second_penetration']}"
        items.append(f"<li>Δρ0 = {_e(step_key(step))} ({f[k + 'steps']} steps): largest error before the first "
                     f"contact {f[k + 'before_contact']}{switch}; {f[k + 'final']} at the end "
                     f"(largest {f[k + 'max']}).</li>")
    ratio = ""
    if _has(f, "fig6.ratio_min"):
        ratio = (f" Dividing the step by {f['fig6.step_ratio']} divides the final error by {f['fig6.ratio_min']} "
                 f"to {f['fig6.ratio_max']}: the paper's QSM is first order in Δρ0.")
    return (f"|θp(QSM) - θp(KSM)| [rad] along ρ0 for mechanism ({_e(name)}), log scale; the KSM is solved exactly at "
            f"every QSM point. Exact zeros (the start point) are not drawn.<ul>{''.join(items)}</ul>"
            f"As the paper says, the error grows while θp moves (no contact) and hardly once it is set; the "
            f"end-of-step contact test lets the finger enter the object by up to about l_i Δθ_i in one step, "
            f"which also resets the error (θp is then held at θpc).{ratio}")


def finger_text(data) -> str:
    """Caption of the finger drawing."""
    return ("The finger drawn from the geometric construction of every joint (<code>core.model.layout</code>, "
            "reading R12, docs/reading.md): proximal phalanx (blue) with the pivot of link d at (e, g) in its frame, the four-bar "
            "a (grey), b (orange), c (green), d (red), the actuator ρ (thick blue) from its fixed end to its "
            "attachment on the line of d, the object points p_c, q_c (grey squares) and the finger's contact "
            f"points x_p, x_q (stars), at the open configuration, at each contact event and at the end of the sweep. "
            f"The second phalanx is drawn n = {data.distal_length * 1e3:g} mm long. Tested: constant link lengths, "
            "the actuator length equals Eq. (14) and the four-bar angles equal Eq. (12) to 1e-12. Axes in mm.")


def margins_text(data, facts) -> str:
    bad = [m for m, d in data.diagnostics.items() if d.ejected]
    state = ("no margin turns negative in any mechanism" if not bad
             else "negative margins (flagged in red) for mechanism(s) " + ", ".join(f"({m})" for m in bad))
    return (f"Ejection margins −f_n [N] (Eq. 22) of each contact along each KSM sweep, from the datasets' "
            f"margin_p and margin_q columns: {state}.")


def variants_text(facts, data) -> str:
    """What the variant study shows, in computed numbers (``tables.variant_facts``)."""
    from core.variant_study import fitted_orders

    f = facts
    orders = ", ".join(f"{_e(v)} {f[f'variants.{v}.order']}" for v in fitted_orders(data.variant_records))
    parts = [f"The {f['variants.count']} QSM variants of the config's <code>report.variants</code> run at every "
             f"step of <code>qsm.steps</code>, down to {f['variants.finest_step']} ({f['variants.finest_steps']} steps), "
             f"on mechanism ({_e(data.figure_mechanism)}), each against the exact KSM at its points "
             f"(<code>variants_{_e(data.figure_mechanism)}.parquet</code>); the whole variant study took "
             f"{f['variants.study_s']}, so no step is left out (the report keeps the summary; each variant's run, "
             f"point by point, is written by <code>finger error-study --variants</code>). Fitted orders of "
             f"the largest th_p error: {orders}. "]
    if _has(f, "variants.target.max_error"):
        parts.append(
            f"With <b>event + corrector</b> at Δρ0 = {f['variants.target.step']} ({f['variants.target.steps']} steps) "
            f"the th_p error stays below {f['variants.target.max_error']} over the whole sweep (the paper's QSM: "
            f"{f['variants.target.paper_max_error']}; at the end {f['variants.target.end_error']}), at "
            f"{f['variants.target.cost_ratio']} times the paper-QSM cost per step ({f['variants.target.wall']} "
            f"against {f['variants.target.paper_wall']} per run): the target of below 1e-6 rad at most 3 times "
            f"the cost is {f['variants.target.met']}. ")
    parts.append("event locates a contact inside the step and splits the step there, so no penetration enters; "
                 "corrector adds one Newton iteration on S = 0 per step (K_M at the prediction), so errors stop "
                 "accumulating; heun replaces the Euler predictor by a second-order one and keeps the paper's "
                 "end-of-step contact test.")
    return "".join(parts)


def variant_step_caption() -> str:
    return ("Largest |θp(QSM) − θp(KSM)| over the sweep [rad] against the step Δρ0 [mm], log-log, one line "
            "per variant with its fitted order in the legend. The dashed line is the exact KSM reference's own "
            "error on each grid (measured: 3 more Newton iterations at each row), the dotted line the 1e-8 rad "
            "floor below which errors are left out of the fits. Exact zeros are drawn at 1e-16 rad.")


def variant_time_caption() -> str:
    return ("The same errors against the measured wall time of one run [s] (the compiled stepping loop, "
            "median of at least 3 timed runs, warm): each point is one step size; a variant to the lower left of another "
            "buys its accuracy more cheaply.")


def design_map_text(facts, data) -> str:
    """What the design map shows (``tables.design_map_facts``)."""
    f, m = facts, data.design_map
    axes = " × ".join(f"{_e(a.name)} from {f[f'map.axis{k}.from']} to {f[f'map.axis{k}.to']} "
                      f"({f[f'map.axis{k}.n']} values{', log' if a.spacing == 'log' else ''})"
                      for k, a in enumerate(m.axes))
    shown = "" if len(m.axes) <= 2 else " The heatmaps show the first two quantities at the first value of the others."
    return (f"The design map in <code>{_e(data.out_dir)}/design_map/</code> (<code>finger design-map</code>): "
            f"{f['map.designs']} of {f['map.expected']} designs around mechanism ({_e(m.mechanism)}), {axes}; "
            f"each design runs the exact KSM over ρ0 up to {m.rho0_stop * 1e3:g} mm. Closing sequence: "
            f"{f['map.class.sequential']} sequential, {f['map.class.coupled']} coupled, "
            f"{f['map.class.simultaneous']} simultaneous, {f['map.failed']} failed; the second phalanx reaches "
            f"the object first in {f['map.second_first']} and {f['map.no_contact']} never touch it. The grasp force "
            f"−(f_np + f_nq) at the last ρ0 ranges from {f['map.grasp_min']} to {f['map.grasp_max']}, the first "
            f"contact from ρ0 = {f['map.first_min']} to {f['map.first_max']}. The star marks the base mechanism; "
            f"grey cells failed or never touch.{shown}")


def render_html(data: ReportData, facts, tables: dict, files: dict) -> str:
    """The single offline page: text, figures (PNG beside it), tables."""
    cfg = data.config
    used = "".join(
        f"<tr><td>{_e(e['file'])}</td><td>{_e(e.get('kind', ''))}</td><td>{_e(e.get('mechanism', ''))}</td>"
        f"<td>{_e(e.get('step_label') or '')}</td><td>{_e(e.get('rows', ''))}</td>"
        f"<td>{'reused' if e['reused'] else 'computed now'}</td><td><code>{_e(str(e.get('sha256', ''))[:16])}</code></td></tr>"
        for e in data.files)
    body = [
        "<h1>Quasi-static modelling of a 2-DOF underactuated finger: the paper's results reproduced</h1>",
        f"<p>Quennouelle &amp; Gosselin (2011), Mechanical Sciences 2, 73-81, doi:10.5194/ms-2-73-2011. "
        f"Config <code>{_e(cfg.path)}</code> (SHA-256 <code>{_e(cfg.sha256)}</code>), "
        f"{len(cfg.mechanisms)} mechanism(s), sweep ρ0 {cfg.sweep.rho0_start * 1e3:g}..{cfg.sweep.rho0_stop * 1e3:g} mm "
        f"({cfg.sweep.points} points). All figures: <a href=\"figures.pdf\">figures.pdf</a>; every number quoted: "
        f"<a href=\"facts.json\">facts.json</a>.</p>",
        "<h2>Fig. 4: the three stages of the grasp</h2>",
        _figure("fig4", fig4_text(facts, data), "theta_p, theta_q and rho against rho0", files),
        "<h2>Fig. 5: the mechanisms in the (θp, θq) plane</h2>",
        _figure("fig5", fig5_text(facts, data), "paths of the mechanisms in the theta_p, theta_q plane", files),
        "<h2>Fig. 6: QSM against KSM</h2>",
        _figure("fig6", fig6_text(facts, data), "QSM discrepancy in theta_p against rho0", files),
        "<h2>The finger</h2>",
        _figure("finger", finger_text(data), "the finger drawn at the open configuration, the contacts and the end", files),
        f'<figure id="grasp"><img src="grasp.gif" alt="animation of the grasp"><figcaption>The grasp of mechanism '
        f"({_e(data.figure_mechanism)}) along the sweep (animated GIF).</figcaption></figure>",
        *_variant_section(data, facts, tables, files),
        "<h2>Contact events</h2>", _table(tables["events"]),
        "<h2>Design diagnostics</h2>", _table(tables["diagnostics"]),
        "<h2>Ejection margins</h2>",
        _figure("margins", margins_text(data, facts), "ejection margins along rho0", files),
        _table(tables["margins"]),
        *_design_map_section(data, facts, files),
        *validation.validation_section(data.validation, tables, files, _e, _figure, _table),
        "<h2>Timings</h2>", _table(tables["timings"]),
        "<h2>Paper vs tool</h2>", _table(tables["paper"]),
        "<h2>Data</h2><p>Read from the Parquet files of <code>" + _e(data.out_dir) + "</code> "
        "(each listed in its <code>manifest.json</code> with the config's SHA-256; an MCAP recording of each run sits beside it).</p>"
        "<table><tr><th>file</th><th>kind</th><th>mechanism</th><th>step</th><th>rows</th><th>this build</th>"
        f"<th>SHA-256</th></tr>{used}</table>",
    ]
    from core import __version__
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            "<title>finger report</title><style>" + CSS + "</style></head><body>\n"
            + "\n".join(body)
            + f"\n<p class=\"note\">Generated by finger {_e(__version__)}.</p></body></html>\n")


def _variant_section(data: ReportData, facts, tables: dict, files: dict) -> list[str]:
    """The QSM variants beyond the paper: two figures, the sentence, the table (none without variants)."""
    if data.variant_records is None:
        return []
    return ["<h2>Beyond the paper: QSM variants</h2>", f"<p>{variants_text(facts, data)}</p>",
            _figure("variants_step", variant_step_caption(), "QSM variant error against step", files),
            _figure("variants_time", variant_time_caption(), "QSM variant error against wall time", files),
            _table(tables["variants"])]


def _design_map_section(data: ReportData, facts, files: dict) -> list[str]:
    """The design map's heatmaps and what they show (none without a map in DIR)."""
    if data.design_map is None:
        return []
    return ["<h2>Design map</h2>",
            _figure("design_map", design_map_text(facts, data),
                    "closing class, th_q change, first-contact rho0 and grasp force over the map", files)]
