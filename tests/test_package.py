import subprocess
import sys

import ocmg_o3d


def test_public_surface_is_explicit():
    for name in ocmg_o3d.__all__:
        assert hasattr(ocmg_o3d, name), name
    assert "refine_normals" in ocmg_o3d.__all__ and "initial_normals" in ocmg_o3d.__all__


def test_import_does_no_work():
    code = "import sys, ocmg_o3d; print(sorted(m for m in ('open3d', 'torch', 'matplotlib') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60).stdout
    assert out.strip() == "[]", f"importing ocmg_o3d imported {out.strip()}"
