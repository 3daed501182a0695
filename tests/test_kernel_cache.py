"""The compiled kernels' cache directory follows the sources, so no kernel runs stale machine code."""

from pathlib import Path

from pacnav_onboard import kernel_cache_dir


def sources(tmp_path: Path) -> Path:
    package = tmp_path / "pkg"
    (package / "sub").mkdir(parents=True)
    (package / "a.py").write_text("x = 1\n")
    (package / "sub" / "b.py").write_text("y = 2\n")
    return package


def test_an_edit_to_any_source_changes_the_directory(tmp_path):
    package = sources(tmp_path)
    env = {"XDG_CACHE_HOME": str(tmp_path / "cache")}
    before = kernel_cache_dir([package], env)
    assert before.startswith(str(tmp_path / "cache" / "pacnav-onboard" / "numba" / "sources-"))
    assert kernel_cache_dir([package], env) == before
    (package / "sub" / "b.py").write_text("y = 3\n")
    assert kernel_cache_dir([package], env) != before


def test_a_configured_directory_is_the_base_and_children_keep_the_choice(tmp_path):
    package = sources(tmp_path)
    chosen = kernel_cache_dir([package], {"NUMBA_CACHE_DIR": "/var/cache/pacnav/uav1"})
    assert Path(chosen).parent == Path("/var/cache/pacnav/uav1")
    assert kernel_cache_dir([package], {"NUMBA_CACHE_DIR": chosen}) == chosen

