"""Shared helpers: the clash binary (``CLASH_BIN``, set by crates/clash/tests/python.rs) runs
``clash eval`` on the same episodes, the reference the Python paths are checked against."""

import json
import math
import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def clash_bin() -> str:
    b = os.environ.get("CLASH_BIN")
    if not b:
        pytest.skip("CLASH_BIN is not set (crates/clash/tests/python.rs sets it to the built binary)")
    return b


def clash_eval(tmp: Path, agent: str, limit: int, split: str = "val_unseen", extra=()) -> dict:
    """Per-episode records of ``clash eval --agent AGENT --limit N [EXTRA…]``, by episode id."""
    out = tmp / f"eval-{agent}-{split}-{limit}"
    subprocess.run([clash_bin(), "eval", "--split", split, "--agent", agent, "--limit", str(limit),
                    "--out", str(out), *extra], check=True, capture_output=True)
    recs = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines() if line.strip()]
    return {r["episode_id"]: r for r in recs}


def same(got, want) -> bool:
    """A measure from Python against `clash eval`'s: equal within 1e-6; JSON writes an
    infinite distance (a stop where no path reaches the goal) as null."""
    if want is None:
        return got is None or not math.isfinite(got)
    return got is not None and abs(got - want) <= 1e-6


@pytest.fixture(autouse=True)
def shipped_models(monkeypatch):
    monkeypatch.setenv("CLASH_MODELS_DIR", str(REPO / "models"))
