"""Write the bundled sample mesh samples/tower_two_arms.stl (run: python scripts/make_sample_mesh.py)."""
from pathlib import Path

from planner_core.synthetic import tower_two_arms

out = Path(__file__).resolve().parent.parent / "samples" / "tower_two_arms.stl"
mesh = tower_two_arms()
mesh.export(out)
print(f"wrote {out}: {len(mesh.faces)} triangles, watertight={mesh.is_watertight}")
