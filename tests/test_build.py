"""Build-level checks: every CUDA kernel compiles with nvcc (even without a GPU or a CUDA torch), the .cu files
stay free of torch headers, the build refuses an environment without torch, info() and the version check."""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import pointfusion
from pointfusion._loader import check_torch_version

ROOT = Path(__file__).resolve().parents[1]
CU_FILES = sorted((ROOT / "csrc" / "cuda").glob("*.cu"))


def _nvcc():
    for cand in (shutil.which("nvcc"), os.path.join(os.environ.get("CUDA_HOME", "/usr/local/cuda"), "bin", "nvcc")):
        if cand and os.path.exists(cand):
            return cand
    return None


def test_cu_files_include_no_torch_headers():
    # docs/build.md, rule 1: kernels must build with nvcc alone, so CI can compile them with a CPU-only torch
    assert CU_FILES, "no .cu files found"
    bad = re.compile(r'#\s*include\s*[<"](ATen|c10|torch|caffe2)/')
    for f in CU_FILES:
        assert not bad.search(f.read_text()), f"{f.name} includes a torch header"


@pytest.mark.parametrize("cu", CU_FILES, ids=lambda p: p.name)
def test_cuda_kernel_compiles_sm90(cu, tmp_path):
    nvcc = _nvcc()
    if nvcc is None:
        pytest.skip("nvcc not found (set CUDA_HOME or put nvcc on PATH); the CUDA kernels were not compiled")
    cmd = [nvcc, "-c", "-arch=sm_90", "-std=c++17", "-O3", "-Werror", "all-warnings", f"-I{ROOT / 'csrc' / 'include'}",
           str(cu), "-o", str(tmp_path / (cu.stem + ".o"))]
    res = subprocess.run(cmd, capture_output=True, text=True)
    assert res.returncode == 0, f"nvcc failed on {cu.name}:\n{res.stderr}"


def test_cmake_without_torch_explains_no_build_isolation(tmp_path):
    cmake = shutil.which("cmake", path=os.path.dirname(sys.executable)) or shutil.which("cmake")
    if cmake is None:
        pytest.skip("cmake not found")
    # an interpreter without torch: a bare venv of the base Python (what an isolated build would see)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    if subprocess.run([str(py), "-c", "import torch"], capture_output=True).returncode == 0:
        pytest.skip("the base interpreter has torch; cannot simulate an isolated build")
    res = subprocess.run([cmake, "-S", str(ROOT), "-B", str(tmp_path / "build"), f"-DPython_EXECUTABLE={py}"],
                         capture_output=True, text=True)
    assert res.returncode != 0
    assert "--no-build-isolation" in res.stderr + res.stdout


def test_info_reports_build():
    info = pointfusion.info()
    assert info["backends"][0] == "cpu"
    assert info["built_with_torch"] == torch.__version__
    assert "CPU" in info["ops"]["knn"] and "Autograd" in info["ops"]["knn"]
    if torch.version.cuda:
        assert "cuda" in info["backends"] and info["cuda_architectures"]
        assert "CUDA" in info["ops"]["knn"]


def test_info_lists_every_schema():
    # info()'s op list comes from the dispatcher: every schema of csrc/pointfusion.cpp (and any op defined from
    # Python), each with its CPU and Meta (fake) kernels
    schemas = re.findall(r'm\.def\("(\w+)\(', (ROOT / "csrc" / "pointfusion.cpp").read_text())
    ops = pointfusion.info()["ops"]
    assert len(schemas) >= 12 and set(schemas) <= set(ops)
    assert all("CPU" in ops[op] and "Meta" in ops[op] for op in schemas), ops


def test_version_mismatch_is_a_clear_import_error():
    with pytest.raises(ImportError, match=r"built against torch 1\.0\.0, but torch .* is installed.*--no-build-isolation"):  # noqa: E501 (one message or literal, kept greppable)
        check_torch_version("1.0.0", torch.__version__)
    check_torch_version(torch.__version__, torch.__version__)
