"""The model card `dancer export` writes next to each model (models/NAME.md).

What a performer or researcher needs before trusting a model file: what it was trained on, its
size, how well it fitted, how exactly the ONNX graph matches PyTorch, and the commands that
reproduce it. Everything comes from the checkpoint, the run folder and the export report.
"""

from __future__ import annotations

import csv
import re
import shlex
from pathlib import Path

from export.run_files import FINAL_NAME

HEAD_WORDS = {"velocity": "mean relative to constant-velocity extrapolation (the first layer's last 66 "
                           "state units are a delay line holding the previous pose)",
              "residual": "mean relative to the input pose", "absolute": "absolute mean"}
# train.py arguments that are not worth repeating on the reproduce line
_SKIP_ARGS = {"data", "out", "resume", "device", "threads", "stage", "stage_count", "stage_of"}


def head_name(cfg: dict) -> str:
    """How the mixture means are expressed: "velocity" (offsets from constant-velocity extrapolation),
    "residual" (from the input pose) or "absolute" (export/model.py)."""
    if cfg.get("velocity"):
        return "velocity"
    return "residual" if cfg.get("residual") else "absolute"


def _data_folder(dataset_id: str) -> str | None:
    """Where `dancer synth-data` writes a dataset of this id: data/synth for version 1 (--version 1),
    data/synth2 for version 2 (the default); None for a dataset that is not synthetic."""
    if not dataset_id.startswith("synth"):
        return None
    return "data/synth" if dataset_id.startswith("synth-v1") else "data/synth2"


def _synth_command(dataset_id: str) -> str:
    """The `dancer synth-data` line that writes a dataset of this id into _data_folder(dataset_id),
    its non-default options spelled out: version 2 synth-v2-seed{S}-{D}x{N}-{L}s (seed, dancers,
    songs, seconds), version 1 synth-v1-seed{S}-{D}x{N}x{T}-{L}s (seed, dancers, stimuli, takes, seconds)."""
    m2 = re.fullmatch(r"synth-v2-seed(\d+)-(\d+)x(\d+)-([\d.]+)s", dataset_id)
    if m2:
        seed, dancers, songs, seconds = int(m2[1]), int(m2[2]), int(m2[3]), float(m2[4])
        extra = [f"--seed {seed}"] * (seed != 0) + [f"--dancers {dancers}"] * (dancers != 6) + \
            [f"--songs {songs}"] * (songs != 24) + [f"--seconds {seconds:g}"] * (seconds != 60)
        return " ".join([f"dancer synth-data --out {_data_folder(dataset_id)}", *extra])
    m = re.fullmatch(r"synth-v1-seed(\d+)-(\d+)x\d+x(\d+)-([\d.]+)s", dataset_id)
    if not m:
        return "dancer synth-data --out data/synth2"
    seed, dancers, takes, seconds = int(m[1]), int(m[2]), int(m[3]), float(m[4])
    extra = [f"--seed {seed}"] * (seed != 0) + [f"--dancers {dancers}"] * (dancers != 3) + \
        [f"--takes {takes}"] * (takes != 3) + [f"--seconds {seconds:g}"] * (seconds != 60)
    return " ".join([f"dancer synth-data --out {_data_folder(dataset_id)} --version 1", *extra])


def _train_command(args: dict, data: str, run_dir: str) -> str:
    parts = ["dancer", "train", "--data", data, "--out", run_dir]
    for key, value in sorted(args.items()):
        if key in _SKIP_ARGS or value is None or value is False:
            continue
        flag = "--" + key.replace("_", "-")
        parts += [flag] if value is True else [flag, str(value)]
    return " ".join(shlex.quote(p) for p in parts)


def _metrics_rows(run_dir: Path) -> list[dict]:
    path = run_dir / "metrics.csv"
    if not path.is_file():
        return []
    with path.open() as f:
        return list(csv.DictReader(f))


def _fmt(value, digits: int = 3) -> str:
    try:
        return f"{float(value):.{digits}f}"
    except (TypeError, ValueError):
        return "–"


def model_card(checkpoint: dict, checkpoint_path: str | None, report: dict, n_parameters: int) -> str:
    """The card as Markdown. report: export_checkpoint's return value."""
    out = Path(report["path"])
    cfg = checkpoint["config"]
    dataset = checkpoint.get("dataset") or {}
    splits = dataset.get("splits") or {}
    args = dict(checkpoint.get("args") or {})
    run_dir = Path(checkpoint_path).parent if checkpoint_path else None
    if run_dir is not None and args.get("stage") and (run_dir / "stages" / str(args["stage"])).is_dir():
        run_dir = run_dir / "stages" / str(args["stage"])  # RUN/final.pt: its curves are the last stage's
    rows = _metrics_rows(run_dir) if run_dir else []
    parity = report["parity"]
    run_name = f"runs/{out.stem}"

    lines = [
        f"# Model card: `{out.name}`",
        "",
        f"- **Architecture:** LSTM-MDN, preset `{cfg.get('preset')}`, LSTM layers {list(cfg['hidden'])}, "
        f"K = {cfg['mixtures']} diagonal Gaussian components over the 66-value pose, "
        f"{HEAD_WORDS[head_name(cfg)]}; "
        f"{n_parameters:,} parameters.",
        f"- **File:** {report['bytes'] / 1e6:.2f} MB, quantisation `{report['quantization']}`, opset "
        f"{report.get('opset', 17)}; inputs `frame` (66 + {len(checkpoint.get('features') or [1, 2, 3])}) and the LSTM states, contract names.",
        f"- **Trained on:** `{dataset.get('id', 'unknown')}` "
        f"({', '.join(f'{len(v) if isinstance(v, list) else v} {k}' for k, v in splits.items())} recordings), "
        f"features {checkpoint.get('features')}, {checkpoint.get('fps')} fps.",
        f"- **Training:** {checkpoint.get('epoch')} epochs, best validation NLL "
        f"{_fmt(checkpoint.get('best_val_nll'), 2)} nats/frame (normalised pose units, summed over 66 values).",
        f"- **Prime:** {len((checkpoint.get('prime') or {}).get('poses') or [])} frames of "
        f"`{(checkpoint.get('prime') or {}).get('source')}` (held out), stored in the model's metadata.",
        "",
        "## Parity (ONNX against PyTorch)",
        "",
        f"A {parity['steps']}-step rollout from the zero state, states fed back, inputs from the prime:",
        "",
        "| | pi_logits | mu | sigma | state (relative) | bound |",
        "|---|---|---|---|---|---|",
        f"| fp32 | {parity['fp32']['pi_logits']:.2e} | {parity['fp32']['mu']:.2e} | {parity['fp32']['sigma']:.2e} "
        f"| {parity['fp32']['state']:.2e} | {parity['fp32_bound']:.0e} |",
    ]
    if "int8" in parity:
        q = parity["int8"]
        lines.append(f"| int8 | {q['pi_logits']:.2e} | {q['mu']:.2e} | {q['sigma']:.2e} | {q['state']:.2e} "
                     f"| mu {parity['int8_mu_bound']:.0e} |")
        lines += ["", f"int8 sampled motion: mean joint speed {parity['speed_int8_m_s']:.3f} m/s against fp32 "
                      f"{parity['speed_fp32_m_s']:.3f} m/s ({100 * parity['speed_rel_diff']:.1f} %, bound "
                      f"{100 * parity['speed_rel_bound']:.0f} %)."]
    if rows:
        lines += ["", "## Learning curve", "",
                  "| epoch | train NLL | val NLL | val NLL, shuffled audio | free run in range | free-run speed ÷ data | seconds |",
                  "|---|---|---|---|---|---|---|"]
        lines += [f"| {r['epoch']} | {_fmt(r.get('train_nll'), 2)} | {_fmt(r.get('val_nll'), 2)} | "
                  f"{_fmt(r.get('val_nll_shuffled_audio'), 2)} | {_fmt(r.get('val_gen_in_range'), 2)} | "
                  f"{_fmt(r.get('val_gen_speed_ratio'), 2)} | {_fmt(r.get('seconds'), 0)} |" for r in rows]
        lines += ["", "A shuffled-audio NLL equal to the val NLL means the model's next-pose prediction does not "
                      "use the audio (docs/audio-matters.md). The free-run columns are the closed-loop check "
                      "(export/train/closed_loop.py closed_loop_check): the bare model danced 30 s on its own samples, 16 runs, "
                      "the fraction of frames within the engine's divergence margin and its speed over the "
                      "recording's."]
    lines += _reproduce_lines(args, str(dataset.get("id", "")), run_name, out, "int8" in parity)
    return "\n".join(lines)


def _reproduce_lines(args: dict, dataset_id: str, run_name: str, out: Path, int8: bool) -> list[str]:
    """The card's Reproduce section: the data, the train command(s) and the export."""
    # a free-run stage (export/train/free_run_stages.py) reproduces as the one command that ran it
    origin = dict(args.get("stage_of") or args)
    data_dir = _data_folder(dataset_id)
    train_line = _train_command(origin, data_dir or "DATASET_DIR", run_name)
    checkpoint_name = "best.pt" if not args.get("stage") else \
        FINAL_NAME if args["stage"] == args.get("stage_count") else f"stages/{args['stage']}/best.pt"
    return [
        "",
        "## Reproduce",
        "",
        "```",
        _synth_command(dataset_id) if data_dir else "# your dataset folder",
        # a fine-tune: its starting point is another run's, which this checkpoint does not describe
        *([f"# fine-tuned from {origin['init']}: train that first (the notes below give the whole chain)"]
          if origin.get("init") else []),
        train_line,
        # a resumed run's checkpoint holds the last invocation's options, which the first one shared
        *([train_line + " --resume"] if origin.get("resume") else []),
        *([f"# the model is its free-run stage {args['stage']}'s best (export/train/free_run_stages.py)"]
          if args.get("stage") else []),
        f"dancer export {run_name}/{checkpoint_name} --out {out.as_posix()}" + (" --int8" if int8 else ""),
        "```",
        "",
        "Training on CPU is deterministic for a seed at one thread; with more threads the numbers differ in the "
        "last digits.",
        "",
    ]


def write_model_card(checkpoint: dict, checkpoint_path: str | None, report: dict, n_parameters: int,
                     notes: str | None = None) -> Path:
    """Write models/NAME.md next to models/NAME.onnx (with `notes`, Markdown, appended); returns its path."""
    path = Path(report["path"]).with_suffix(".md")
    text = model_card(checkpoint, checkpoint_path, report, n_parameters)
    path.write_text(text if not notes else text.rstrip("\n") + "\n\n" + notes.strip("\n") + "\n")
    return path
