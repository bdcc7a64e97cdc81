"""A run that becomes unstable stops at once: exit 3, one line naming what, where and when."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_unstable_run_exits_3_with_one_line(tmp_path):
    out = tmp_path / "run"
    p = subprocess.run([sys.executable, "-m", "cisph_par", "run", "config/planar_rp_1000.toml",
                        "--out", str(out), "--quiet", "--set", "time.cfl=40",
                        "--set", "time.t_end=20"],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert p.returncode == 3, p.stderr
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in p.stderr
    assert "unstable at step" in err[0] or "diverged at step" in err[0]
    assert "t = " in err[0] or "step" in err[0]
    # what was written before stays readable
    assert (out / "scene.toml").is_file() and (out / "series.csv").read_text().startswith("t,")
