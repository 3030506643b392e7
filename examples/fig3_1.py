"""Figure 3-1 of the paper: one interaction site on an infinite cylinder.

    python examples/fig3_1.py [OUT.png]

Writes docs/figures/fig3_1.png by default and prints the summary.
"""

from __future__ import annotations

import sys
from pathlib import Path

from cylinder_figure import draw

from dexqp import load_task, plan
from dexqp.io.cli import summary

HERE = Path(__file__).resolve().parent
out = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE.parent / "docs" / "figures" / "fig3_1.png"
result = plan(load_task(HERE / "tasks" / "fig3_1_single_site.toml"))
print(summary(result))
draw(result, 0, out, "Figure 3-1: a single site migrates to the top of the cylinder")
print(f"wrote {out}")
