"""One writer for every benchmark table: a markdown table on stdout (and ``--md FILE``) and a JSON
file (``--json FILE``), both headed by the machine, the dataset manifest's hash and the command.

JSON layout: ``{"title", "header": {"machine", "manifest_sha256", "command", ...}, "columns",
"rows": [{"method", "protocol", "psnr", "ssim", "rmse", "mae", "ms", "device", ...}], "notes",
...extra}``.
"""

from __future__ import annotations

import hashlib
import math
import os
import platform
import shlex
import sys
from pathlib import Path

from superlidar.io.atomic import write_json, write_text

BASE_COLUMNS = ("method", "protocol", "psnr", "ssim", "rmse", "mae", "ms", "device")


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> dict:
    """Where the numbers were measured."""
    info = {"host": platform.node(), "os": f"{platform.system()} {platform.release()}",
            "cpu": _cpu_model(), "cores": os.cpu_count(), "python": platform.python_version()}
    torch = sys.modules.get("torch")
    if torch is not None:
        info["torch"] = torch.__version__
        info["torch_threads"] = torch.get_num_threads()
        if torch.cuda.is_available():
            info["gpu"] = torch.cuda.get_device_name(0)
    return info


def file_sha256(path: str | os.PathLike | None) -> str | None:
    if path is None or not Path(path).is_file():
        return None
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def command_line(name: str, args) -> str:
    """The full command that reproduces this run: ``superlidar <name>`` and every option's value."""
    parts = ["superlidar", *name.split()]
    for key, val in sorted(vars(args).items()):
        if val is None or val is False or key.startswith("_") or key == "config":
            continue
        if key == "overrides":          # --set KEY=VALUE, in their order
            parts += [x for item in val for x in ("--set", item)]
            continue
        flag = "--config" if key == "config_file" else "--" + key.replace("_", "-")
        if val is True:
            parts.append(flag)
        elif isinstance(val, (list, tuple)):
            parts += [flag, *map(str, val)]
        else:
            parts += [flag, str(val)]
    return " ".join(shlex.quote(p) for p in parts)


def header(command: str, manifest: str | os.PathLike | None = None, **extra) -> dict:
    h = {"machine": machine(), "manifest_sha256": file_sha256(manifest),
         "manifest": str(manifest) if manifest else None, "command": command}
    h.update(extra)
    return h


def _fmt(val, key: str) -> str:
    if val is None:
        return "-"
    if isinstance(val, float):
        if math.isnan(val):
            return "-"
        if key.startswith("psnr") or key == "ssim":
            return f"{val:.3f}"
        if key in ("rmse", "mae"):
            return f"{val:.4f}"
        if key == "ms":
            return f"{val:.1f}"
        return f"{val:.3g}"
    return str(val)


def markdown(rows: list[dict], columns: list[str]) -> str:
    """A GitHub markdown table; PSNR and SSIM share a column as in the paper's Table I."""
    cols = list(columns)
    names = []
    for c in cols:
        names.append({"psnr": "PSNR / SSIM", "rmse": "RMSE", "mae": "MAE", "ms": "Time (ms)",
                      "method": "Method", "protocol": "Protocol", "device": "Device",
                      "psnr_min": "PSNR min", "psnr_max": "PSNR max", "speed": "Speed (m/s)",
                      "frames": "Sweeps", "target": "Target", "hide": "Hidden share",
                      "file": "File"}.get(c, c))
    keep = [i for i, c in enumerate(cols) if c != "ssim"]
    lines = ["| " + " | ".join(names[i] for i in keep) + " |",
             "|" + "|".join(" --- " for _ in keep) + "|"]
    for r in rows:
        cells = []
        for i in keep:
            c = cols[i]
            if c == "psnr":
                cells.append(f"{_fmt(r.get('psnr'), 'psnr')} / {_fmt(r.get('ssim'), 'ssim')}")
            else:
                cells.append(_fmt(r.get(c), c))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def render(title: str, head: dict, rows: list[dict], columns: list[str], notes: list[str]) -> str:
    m = head["machine"]
    out = [f"### {title}", "",
           f"- command: `{head['command']}`",
           f"- machine: {m.get('cpu')} ({m.get('cores')} cores), {m.get('os')}, python {m.get('python')}"
           + (f", torch {m['torch']}" if "torch" in m else "") + (f", GPU {m['gpu']}" if "gpu" in m else ""),
           f"- dataset manifest sha256: {head.get('manifest_sha256') or '-'}", ""]
    for k, v in head.items():
        if k not in ("machine", "manifest_sha256", "manifest", "command"):
            out.insert(-1, f"- {k}: {v}")
    out.append(markdown(rows, columns))
    if notes:
        out += [""] + [f"- {n}" for n in notes]
    return "\n".join(out) + "\n"


def emit(title: str, head: dict, rows: list[dict], columns: list[str], md=None, json_path=None,
         notes: list[str] | None = None, **extra) -> str:
    """Print the table, write ``md`` and ``json_path`` atomically; returns the markdown."""
    notes = list(notes or [])
    text = render(title, head, rows, columns, notes)
    sys.stdout.write(text)
    sys.stdout.flush()
    if md:
        write_text(md, text)
    if json_path:
        clean = [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()} for r in rows]
        write_json(json_path, {"title": title, "header": head, "columns": list(columns), "rows": clean,
                               "notes": notes, **extra})
    return text
