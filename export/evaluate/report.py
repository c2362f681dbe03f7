"""The report of `dancer evaluate`: the headline table, the findings (plain statements of what the
numbers say, including where the model does not follow the music), report.md and report.json's
JSON-safe form, and the training curves it shows.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from engine.contract import MODES
from engine.errors import UsageError
from export.evaluate.conditions import CONDITION_LABELS, CONDITIONS
from export.evaluate.scores import MEASURE_KEYS_BASE, NLL_BLOCK_S


def read_training_metrics(model, model_path: Path, metrics_path: str | None) -> list[dict]:
    """Training curves: --metrics CSV, else meta["training"]["metrics"], else M.metrics.csv / metrics.csv beside M."""
    candidates = [Path(metrics_path)] if metrics_path else []
    embedded = (model.meta.get("training") or {}).get("metrics") or (model.meta.get("training") or {}).get("history")
    if not candidates and isinstance(embedded, list) and embedded:
        return [dict(row) for row in embedded]
    candidates += [model_path.with_suffix(".metrics.csv"), model_path.parent / "metrics.csv"]
    for path in candidates:
        if path.is_file():
            try:
                with path.open() as f:
                    return [{k: float(v) for k, v in row.items() if v not in (None, "")} for row in csv.DictReader(f)]
            except (OSError, ValueError) as exc:
                raise UsageError(f"{path}: not a readable metrics CSV ({exc})") from None
        elif metrics_path and path == Path(metrics_path):
            raise UsageError(f"{path}: no such metrics file")
    return []


def _ratio(a, b):
    return None if a is None or b is None or b == 0 else float(a) / float(b)


def headline(report: dict) -> dict:
    """The closed-loop summary, per condition, of `generate` mode (what `dancer run` does) under
    the engine's rules: {condition: {resets_per_min, collapsed_fraction, steered_fraction, fid_k, fid_k_ratio,
    hand_speed_ratio, body_speed_ratio, coupling_ratio: {key: generated r / dataset r},
    beat_align, beat_align_offbeat, stable_runs: "k/n" (the bare model's long free run),
    first_bad_s (its median seconds to the first bad frame),
    long_resets_per_min (the same long run under the engine's rules)}}.
    Ratios are against the recordings (speeds, FID_k of training vs test recordings) and the
    dataset's documented couplings; None where undefined (no beats, no coupling, silence)."""
    res, ref = report["conditions"], report["reference"]
    st = report.get("stability") or {"conditions": {}}
    out = {}
    for c in CONDITIONS:
        g = res[c]["generate"]
        row = {"resets_per_min": spread_mean(g.get("resets_per_min")), "collapsed_fraction": spread_mean(g.get("collapsed_fraction")),
               "steered_fraction": spread_mean(g.get("steered_fraction")),
               "fid_k": spread_mean(g.get("fid_k")), "fid_k_ratio": _ratio(spread_mean(g.get("fid_k")), spread_mean(ref.get("fid_k"))),
               "hand_speed_ratio": _ratio(spread_mean(g.get("speed_hands_mps")), spread_mean(ref.get("speed_hands_mps"))),
               "body_speed_ratio": _ratio(spread_mean(g.get("speed_body_mps")), spread_mean(ref.get("speed_body_mps"))),
               "coupling_ratio": {}, "beat_align": spread_mean(g.get("beat_align")),
               "beat_align_offbeat": spread_mean(g.get("beat_align_offbeat"))}
        for cp in report["couplings"]:
            key = f"r_{cp['measure']}~{cp['feature']}"
            row["coupling_ratio"][key] = _ratio(spread_mean(g.get(key)), true_r(cp))
        runs = (st["conditions"].get(c) or {}).get("runs")
        row["stable_runs"] = f"{sum(r['stable'] for r in runs)}/{len(runs)}" if runs else None
        row["first_bad_s"] = float(np.median([r["first_bad_s"] for r in runs])) if runs else None
        long_run = (st["conditions"].get(c) or {}).get("engine") or {}
        row["long_resets_per_min"] = spread_mean(long_run.get("resets_per_min"))
        row.update(tempo_headline(g))
        out[c] = row
    return out


def tempo_headline(entry: dict) -> dict:
    """A mode entry's tempo-following figures (export/evaluate/tempo_following.py), None where not measured
    (no tempo, no change, or a report written before they were): the fraction of runs whose dominant
    rhythm follows the tempo, the mean distance to the nearest simple ratio, the fraction of tempo
    changes followed and the mean seconds to follow one."""
    return {key: spread_mean(entry.get(key)) for key in
            ("tempo_follows", "tempo_ratio_distance", "tempo_changes_followed", "tempo_follow_time_s")}


def true_r(coupling: dict) -> float | None:
    """The dataset's measured r of a coupling (synth writes measured_r_mean over its recordings)."""
    value = coupling.get("measured_r", coupling.get("measured_r_mean"))
    return None if value is None else float(value)


def spread_mean(entry, key="mean"):
    """A spread entry's mean (or `key`); None for a missing entry."""
    return None if entry is None else entry.get(key)


def listening_shown(gap: dict) -> bool:
    """The listening verdict from a spread of NLL gaps (other audio - own music) over independent
    units (blocks of NLL_BLOCK_S >= 20 s): shown only when the mean gap exceeds 2 standard errors
    over at least two units; one unit has no standard error, so it shows nothing."""
    mean, sem, n = gap.get("mean"), gap.get("sem"), gap.get("n") or 0
    return mean is not None and n >= 2 and mean > 2 * (sem or 0.0)


def findings(report: dict) -> list[str]:
    """Plain statements of what the numbers say, including where the model does not follow the music."""
    res, base, ref = report["conditions"], report["baselines"], report["reference"]
    lines = []
    own = spread_mean(res["own"]["follow"]["nll"])
    cv = spread_mean(base["constant_velocity"]["nll"])
    hold = spread_mean(base["hold"]["nll"])
    if own is not None and cv is not None:
        verdict = "beats" if own < cv else "does NOT beat"
        lines.append(f"Next-frame NLL with its own music: {own:.1f} nats/frame; the model {verdict} constant-velocity "
                     f"extrapolation ({cv:.1f}) and {'beats' if own < hold else 'does NOT beat'} hold-last-pose ({hold:.1f}).")
    for c in CONDITIONS[1:]:
        gap = res[c]["follow"].get("nll_gap_vs_own", {}).get("blocks", {})
        mean, sem, n = gap.get("mean"), gap.get("sem"), gap.get("n")
        if mean is None:
            continue
        listens = listening_shown(gap)
        where = ""
        if c == "unseen":
            srcs = sorted({u["source"] for u in report["settings"].get("unseen_song") or []})
            where = f" [unseen song: {'; '.join(srcs)}]" if srcs else ""
        lines.append(f"NLL gap {CONDITION_LABELS[c]} - own music: {mean:+.2f} ± {sem:.2f} nats/frame (s.e. over {n} "
                     f"blocks of {NLL_BLOCK_S:g} s){where}: " + (
                         "own music is more likely — evidence of listening." if listens else
                         "listening not shown (the gap is within 2 standard errors, reversed, or from one block)."))
    for c in report["couplings"]:
        key = f"r_{c['measure']}~{c['feature']}"
        gen = spread_mean(res["own"]["generate"].get(key))
        fol = spread_mean(res["own"]["follow"].get(key))
        real = spread_mean(ref.get(key))
        true = true_r(c)
        if gen is None:
            continue
        weak = real is not None and abs(gen) < 0.5 * abs(real)
        lines.append(f"Coupling {c['measure']} ~ {c['feature']} (lag {float(c.get('lag_s', 0)):.2f} s): generated r = {gen:+.2f} "
                     f"(follow {fol:+.2f}), test recordings {real:+.2f}" + (f", dataset {true:+.2f}" if true is not None else "")
                     + (" — the generated motion does not reproduce this coupling." if weak else "."))
    on, off = (spread_mean(res["own"]["generate"].get(k)) for k in ("beat_align", "beat_align_offbeat"))
    f_on, f_off = (spread_mean(res["own"]["follow"].get(k)) for k in ("beat_align", "beat_align_offbeat"))
    r_on, r_off = (spread_mean(ref.get(k)) for k in ("beat_align", "beat_align_offbeat"))
    if None not in (on, off, r_on, r_off):
        # Locking shows as a difference between the beat grid and the half-beat grid; the
        # recordings say which side a locked dancer's speed minima fall on.
        rec_lock, gen_lock = r_on - r_off, on - off
        if abs(rec_lock) < 0.1:
            verdict = "the recordings themselves show no beat locking by this measure."
        elif np.sign(gen_lock) == np.sign(rec_lock) and abs(gen_lock) >= 0.5 * abs(rec_lock):
            verdict = "the generated motion locks to the beat as the recordings do."
        else:
            verdict = "the generated motion does NOT lock to the beat as the recordings do."
        lines.append(f"Beat alignment, own music (beat grid / half-beat grid): recordings {r_on:.2f} / {r_off:.2f}, "
                     f"generate {on:.2f} / {off:.2f}, follow {f_on:.2f} / {f_off:.2f}: {verdict}")
    j_own, j_noise = spread_mean(res["own"]["follow"]["jerk_mps3"]), spread_mean(res["noise"]["follow"]["jerk_mps3"])
    if j_own is not None and j_noise is not None:
        lines.append(f"Jitter (follow, mean jerk): own music {j_own:.1f}, white noise {j_noise:.1f} m/s^3, recordings "
                     f"{spread_mean(ref['jerk_mps3']):.1f} (the paper saw more jitter under noise: "
                     f"{'reproduced' if j_noise > 1.05 * j_own else 'not reproduced'}).")
    resets = {c: spread_mean(res[c]["generate"].get("resets_per_min")) for c in CONDITIONS}
    if resets["own"] is not None:
        lines.append("Generate mode runs under the live engine's bad-output rule (state and pose back to the prime "
                     "snapshot when a draw leaves the range or its body shape leaves the training set's): resets per minute " +
                     ", ".join(f"{CONDITION_LABELS[c]} {v:.1f}" for c, v in resets.items() if v is not None) + ".")
    steered = {c: spread_mean(res[c]["generate"].get("steered_fraction")) for c in CONDITIONS}
    if report["settings"].get("steer") and steered["own"] is not None:
        lines.append("The engine's body keeper (engine.steer) pulled the body shape back into the training range on "
                     "this fraction of generated frames: " +
                     ", ".join(f"{CONDITION_LABELS[c]} {v:.2f}" for c, v in steered.items() if v is not None) +
                     " (how often the model alone would drift out of it).")
    elif not report["settings"].get("steer", True):
        lines.append("Measured without the engine's body keeper (--no-steer): the model under the reset rule alone.")
    tempo = tempo_finding(report)
    if tempo:
        lines.append(tempo)
    if report.get("stability"):
        lines.append(_stability_finding(report["stability"], report["headline"]))
    return lines


def _stability_finding(st: dict, head: dict) -> str:
    """The findings' line on the bare model's long free run (head: `headline`'s rows)."""
    bad = [c for c, v in st["conditions"].items() if v["stable_fraction"] < 1.0]
    text = f"Free running for {st['seconds'] / 60:.1f} min, the bare model (no reset rule): "
    if not bad:
        return text + "every run stayed in range, neither froze nor exploded."
    return (text + f"runs failed (froze, exploded or left the range) under: {', '.join(bad)}; median seconds to "
            "the first bad frame: " + ", ".join(f"{c} {head[c]['first_bad_s']:.1f}" for c in bad) + ".")


def _fmt(entry, digits=2) -> str:
    if not isinstance(entry, dict) or entry.get("mean") is None:
        return "–"
    std = entry.get("std")
    return f"{entry['mean']:.{digits}f}" + (f" ± {std:.{digits}f}" if std else "")


def report_markdown(report: dict) -> str:
    res, st = report["conditions"], report["settings"]
    lines = [f"# dancer evaluate: {Path(report['model']).name} on {report['dataset_id']}", "",
             f"Test recordings {', '.join(st['recordings'])} ({st['seconds']:g} s each), {st['seeds']} seeds, "
             f"prime {st['prime_s']:g} s, temperature {st['temperature']:g}, sigma temperature {st['sigma_temperature']:g}, "
             f"body keeper {'on' if st.get('steer') else 'off'}. "
             f"Values are mean ± std over recordings × seeds (NLL: over recordings; follow-mode NLL has no seed).", "",
             "## Findings", ""]
    lines += [f"- {f}" for f in report["findings"]] + [""]
    lines += headline_markdown(report)
    lines += tempo_markdown(report)
    lines += ["## Likelihood (follow mode)", "",
              "| predictor | NLL (nats/frame, units) | NLL (metres) | mean joint error (mm) | gap to own music (blocks) |",
              "|---|---|---|---|---|"]
    for c in CONDITIONS:
        e = res[c]["follow"]
        gap = e.get("nll_gap_vs_own", {}).get("blocks")
        gap_s = f"{gap['mean']:+.2f} ± {gap['sem']:.2f} (s.e., n={gap['n']})" if gap and gap.get("mean") is not None else "–"
        lines.append(f"| model, {CONDITION_LABELS[c]} | {_fmt(e['nll'])} | {_fmt(e['nll_m'])} | "
                     f"{_fmt(e['mean_joint_error_mm'], 1)} | {gap_s} |")
    for kind, b in report["baselines"].items():
        lines.append(f"| {kind.replace('_', ' ')} (Gaussian fitted on train) | {_fmt(b['nll'])} | {_fmt(b['nll_m'])} | "
                     f"{_fmt(b['mean_joint_error_mm'], 1)} | – |")
    keys = [k for k in res["own"]["follow"] if k in MEASURE_KEYS_BASE or k.startswith("r_")] + ["fid_k", "resets_per_min"]
    lines += ["", "## Motion measures", "", "| measure | recordings | " +
              " | ".join(f"{m} {CONDITION_LABELS[c]}" for m in MODES for c in CONDITIONS) + " |",
              "|---|---|" + "---|" * (len(MODES) * len(CONDITIONS))]
    for k in keys:
        lines.append(f"| {k} | {_fmt(report['reference'].get(k))} | " +
                     " | ".join(_fmt(res[c][m].get(k)) for m in MODES for c in CONDITIONS) + " |")
    lines += ["", "Couplings documented by the dataset: " + "; ".join(
        f"{c['measure']} ~ {c['feature']} (lag {float(c.get('lag_s', 0)):.2f} s, strength {c.get('strength')}, "
        f"measured r {true_r(c) if true_r(c) is None else round(true_r(c), 2)})" for c in report["couplings"]) + ".", "",
        f"Beat alignment: {st['beat_align']['definition']}; sigma {st['beat_align']['sigma_s']} s, speed smoothed "
        f"{st['beat_align']['smooth_s']:.3f} s; music beats = {st['beat_align']['music_beats']}; `beat_align_offbeat` is "
        "the same motion against the half beats, the midpoints of neighbouring beats (the other phase; they move "
        "with the beat through a tempo change). Undefined (–) without beats.",
        f"FID_k: kinetic features ({st['fid_k']['features']}) of {st['fid_k']['window_s']:g} s windows, z-scored by the "
        "real set, Fréchet distance against the test recordings; `recordings` is training against test recordings.", ""]
    if report.get("stability"):
        s = report["stability"]
        lines += [f"## Free running ({s['seconds'] / 60:.1f} min, {s['seeds']} seeds, primed by {s['prime_recording']})", "",
                  "| condition | stable runs | in range | collapsed | first bad frame (s, each run) | frozen windows | exploded | max |coord| (m) |",
                  "|---|---|---|---|---|---|---|---|"]
        for c, v in s["conditions"].items():
            runs = v["runs"]
            lines.append(f"| {CONDITION_LABELS[c]} | {sum(r['stable'] for r in runs)}/{len(runs)} | "
                         f"{_fmt(v['in_range_fraction'], 3)} | {_fmt(v.get('collapsed_fraction'), 3)} | "
                         f"{_first_bad(runs)} | "
                         f"{sum(r['frozen_windows'] for r in runs)} | "
                         f"{sum(r['exploded'] for r in runs)} | {max(r['max_abs_m'] for r in runs):.2f} |")
        lines.append("")
    lines += ["## Pictures", ""]
    for key, name in report["pictures"].items():
        lines.append(f"![{key}]({name})")
    if "learning_curves" not in report["pictures"]:
        lines.append("(no training metrics found: pass --metrics RUN_DIR/metrics.csv for learning curves)")
    lines += ["", f"Took {report['timing_s']['total']:.0f} s (rollout {report['timing_s']['rollout']:.0f} s).", ""]
    return "\n".join(lines)


def _first_bad(runs: list[dict]) -> str:
    """Each run's seconds to its first bad frame."""
    return ", ".join(f"{r['first_bad_s']:.1f}" for r in runs)


def headline_markdown(report: dict) -> list[str]:
    """The headline table (see `headline`) as markdown lines."""
    head = report.get("headline")
    if not head:
        return []
    keys = [f"r_{cp['measure']}~{cp['feature']}" for cp in report["couplings"]]
    st = report.get("stability")

    def num(v, digits=2):
        return "–" if v is None else f"{v:.{digits}f}"

    rows = [("resets per minute", lambda h: num(h["resets_per_min"])),
            ("collapsed fraction", lambda h: num(h["collapsed_fraction"], 3)),
            ("steered fraction (body keeper)", lambda h: num(h.get("steered_fraction"), 3)),
            ("FID_k (× recordings')", lambda h: "–" if h["fid_k"] is None else
             f"{h['fid_k']:.1f} (×{h['fid_k_ratio']:.1f})" if h["fid_k_ratio"] is not None else f"{h['fid_k']:.1f}"),
            ("hand speed ÷ recordings'", lambda h: num(h["hand_speed_ratio"])),
            ("body speed ÷ recordings'", lambda h: num(h["body_speed_ratio"]))]
    rows += [(f"{k[2:]} r ÷ dataset's", (lambda key: lambda h: num(h["coupling_ratio"].get(key)))(k)) for k in keys]
    rows += [("beat alignment (beat / half-beat grid)", lambda h: "–" if h["beat_align"] is None else
              f"{h['beat_align']:.2f} / {num(h['beat_align_offbeat'])}")]
    rows += [("dominant rhythm a simple ratio of the tempo (±5 %): fraction of runs", lambda h: num(h.get("tempo_follows"))),
             ("its distance to the nearest simple ratio (relative)", lambda h: num(h.get("tempo_ratio_distance"), 3)),
             ("follows a tempo change: seconds (fraction of changes followed)", lambda h: "–"
              if h.get("tempo_changes_followed") is None else
              f"{num(h.get('tempo_follow_time_s'), 1)} ({h['tempo_changes_followed']:.2f})")]
    if st:
        rows.append((f"bare model, {st['seconds'] / 60:.0f} min free run: stable runs", lambda h: h["stable_runs"] or "–"))
        rows.append(("bare model: seconds to its first bad frame (median)", lambda h: num(h.get("first_bad_s"), 1)))
        rows.append((f"{st['seconds'] / 60:.0f} min under the engine's rules: resets per minute",
                     lambda h: num(h.get("long_resets_per_min"))))
    lines = ["## Headline: free-running `generate` mode under the engine's rules", "",
             "| measure | " + " | ".join(CONDITION_LABELS[c] for c in CONDITIONS) + " |",
             "|---|" + "---|" * len(CONDITIONS)]
    for label, fn in rows:
        lines.append(f"| {label} | " + " | ".join(fn(head[c]) for c in CONDITIONS) + " |")
    ref = report["reference"]
    lines += ["", f"Recordings: FID_k {num(spread_mean(ref.get('fid_k')), 1)} (training vs test recordings), hand speed "
              f"{num(spread_mean(ref.get('speed_hands_mps')))} m/s, body speed {num(spread_mean(ref.get('speed_body_mps')))} m/s, beat alignment "
              f"{num(spread_mean(ref.get('beat_align')))} / {num(spread_mean(ref.get('beat_align_offbeat')))}, "
              f"dominant rhythm a simple ratio of the tempo in a fraction {num(spread_mean(ref.get('tempo_follows')))} "
              "of them. A coupling ratio is the generated "
              "motion's r with the features it heard over the dataset's documented r (1 = reproduced).", ""]
    return lines


def tempo_markdown(report: dict) -> list[str]:
    """The tempo-following table, one row per test recording with a tempo: the song's tempo, the
    recording's dominant rhythm, and generate mode's per condition (median over seeds, runs that
    follow); [] for a report without them or songs without a tempo."""
    ref = report["reference"].get("tempo_by_recording")
    if not ref or not any(r["tempo_bpm"] for r in ref):
        return []
    gen = {c: report["conditions"][c]["generate"].get("tempo_by_recording") or [] for c in ("own", "unseen")}

    def cell(r: dict | None) -> str:
        if not r or not r["tempo_bpm"]:
            return "–"
        hz = [x for x in r["rhythm_hz"] if x is not None]
        follows = [x for x in r["tempo_follows"] if x is not None]
        ratios = [x for x, d in zip(r["tempo_ratio"], r["tempo_ratio_distance"]) if x is not None]
        if not hz:
            return "–"
        return (f"{np.median(hz):.2f} Hz at {r['tempo_bpm']:.0f} BPM, ×{max(set(ratios), key=ratios.count):g} "
                f"({int(sum(follows))}/{len(follows)} follow)" if ratios else f"{np.median(hz):.2f} Hz")

    lines = ["## Tempo following", "",
             "Dominant rhythm (peak of the mean joint speed spectrum, docs/datasets.md, \"Tempo following in `dancer evaluate`\") against "
             "the song's tempo: the nearest simple ratio (¼, ½, 1, 2) and how many runs lie within ±5 % of it.", "",
             "| recording | recorded dance | generate, own music | generate, unseen song |", "|---|---|---|---|"]
    for i, name in enumerate(report["settings"]["recordings"]):
        lines.append(f"| {name} | {cell(ref[i])} | " +
                     " | ".join(cell(gen[c][i] if i < len(gen[c]) else None) for c in ("own", "unseen")) + " |")
    return lines + [""]


def tempo_finding(report: dict) -> str | None:
    """The findings' line on tempo following with the own music (None without a tempo)."""
    own, ref = report["conditions"]["own"]["generate"], report["reference"]
    runs, dancers = own.get("tempo_follows") or {}, ref.get("tempo_follows") or {}
    if runs.get("mean") is None:
        return None
    text = (f"Tempo following, own music: the generated dance's dominant rhythm is a simple ratio of the song's tempo "
            f"(¼, ½, 1 or 2, ±5 %) in {runs['mean']:.0%} of {runs['n']} runs")
    if dancers.get("mean") is not None:
        text += f"; the recorded dances' in {dancers['mean']:.0%} of {dancers['n']}"
    changed = own.get("tempo_changes_followed") or {}
    if changed.get("mean") is not None:
        seconds = (own.get("tempo_follow_time_s") or {}).get("mean")
        text += (f"; after a tempo change it follows the new tempo in {changed['mean']:.0%} of the runs"
                 + (f", {seconds:.1f} s after the change (mean)" if seconds is not None else ""))
    return text + "."


def jsonable(value):
    """report -> plain JSON values: numpy scalars and arrays as numbers and lists, NaN and inf as None."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    return value
