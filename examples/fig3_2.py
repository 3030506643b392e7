"""Figure 3-2 of the paper: a migrating site completes a fixed one on an infinite cylinder.

    python examples/fig3_2.py [OUT.png]

Writes docs/figures/fig3_2.png by default and prints the summary.
"""

from __future__ import annotations

import sys
from pathlib import Path

from cylinder_figure import draw

from dexqp import load_task, plan
from dexqp.io.cli import summary

HERE = Path(__file__).resolve().parent
out = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE.parent / "docs" / "figures" / "fig3_2.png"
result = plan(load_task(HERE / "tasks" / "fig3_2_two_sites.toml"))
print(summary(result))
draw(result, 1, out, "Figure 3-2: the migrating site completes the fixed one", center_deg=180)
print(f"wrote {out}")
