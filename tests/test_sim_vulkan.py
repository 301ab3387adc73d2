"""How annotate.sim.vulkan picks a Vulkan driver (the decision only; no Vulkan instance is made)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from annotate.sim import vulkan


@pytest.fixture(autouse=True)
def fresh(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setattr(vulkan, "_SETUP", None)
    for var in ("VK_ICD_FILENAMES", "VK_DRIVER_FILES"):  # set-then-delete so that teardown restores them
        monkeypatch.setenv(var, "")
        monkeypatch.delenv(var)
    monkeypatch.setenv("HYT_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(vulkan, "ICD_DIRS", (str(tmp_path / "icd.d"),))
    monkeypatch.setattr(vulkan, "_has_gpu_device", lambda: False)


def _lavapipe(cache: Path, library_exists: bool = True) -> Path:
    folder = cache / "lavapipe"
    lib = folder / vulkan.LAVAPIPE_LIBDIR / "libvulkan_lvp.so"
    lib.parent.mkdir(parents=True)
    if library_exists:
        lib.write_bytes(b"")
    (folder / "icd.json").write_text(json.dumps({"file_format_version": "1.0.0", "ICD": {"library_path": str(lib)}}))
    return folder


def test_no_driver_says_to_run_setup(tmp_path: Path) -> None:
    with pytest.raises(vulkan.VulkanNotFound, match="scripts/setup.sh"):
        vulkan.ensure_vulkan()


def test_private_lavapipe_is_used_and_exported(tmp_path: Path) -> None:
    folder = _lavapipe(tmp_path / "cache")
    setup = vulkan.ensure_vulkan()
    assert setup.kind == "lavapipe" and setup.render_backend == "sapien_cpu"
    assert vulkan.os.environ["VK_ICD_FILENAMES"] == str(folder / "icd.json")
    assert vulkan.os.environ.get("XDG_RUNTIME_DIR")
    assert vulkan.ensure_vulkan() is setup  # decided once per process


def test_broken_lavapipe_names_the_missing_library(tmp_path: Path) -> None:
    _lavapipe(tmp_path / "cache", library_exists=False)
    with pytest.raises(vulkan.VulkanNotFound, match="libvulkan_lvp.so"):
        vulkan.ensure_vulkan()


def test_users_choice_wins(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    _lavapipe(tmp_path / "cache")
    monkeypatch.setenv("VK_ICD_FILENAMES", "/opt/vendor/icd.json")
    setup = vulkan.ensure_vulkan()
    assert setup.kind == "user" and setup.icd == "/opt/vendor/icd.json"
    assert vulkan.os.environ["VK_ICD_FILENAMES"] == "/opt/vendor/icd.json"


def test_gpu_driver_preferred_over_lavapipe(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    _lavapipe(tmp_path / "cache")
    icd_dir = tmp_path / "icd.d"
    icd_dir.mkdir()
    (icd_dir / "lvp_icd.x86_64.json").write_text("{}")
    assert vulkan.gpu_icds() == []  # Mesa's CPU driver is not a GPU
    (icd_dir / "nvidia_icd.json").write_text("{}")
    monkeypatch.setattr(vulkan, "_has_gpu_device", lambda: True)
    setup = vulkan.ensure_vulkan()
    assert setup.kind == "gpu" and setup.icd == str(icd_dir / "nvidia_icd.json")
    assert "VK_ICD_FILENAMES" not in vulkan.os.environ  # the system loader finds it
