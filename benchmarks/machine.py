"""The machine a benchmark ran on, recorded beside its numbers."""

from __future__ import annotations

import os
import platform


def machine() -> dict:
    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "load_average_1min_at_start": round(load, 2),
    }


def machine_line(info: dict) -> str:
    return f"{info['cpu']}, {info['cores']} cores, Python {info['python']}, load average {info['load_average_1min_at_start']} at start"
