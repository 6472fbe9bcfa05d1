import os
import subprocess
import sys
import zipfile
from pathlib import Path

import latent_envs

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_ships_the_catalogue_and_works_installed(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(tmp_path / "dist")], check=True)
    (wheel,) = (tmp_path / "dist").glob("latent_envs-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "latent_envs/py.typed" in names  # type checkers read the package's annotations (PEP 561)
    for family in ("mountaincar", "reacher", "hopper", "halfcheetah"):
        assert f"latent_envs/tasks/{family}.json" in names
    bundled = latent_envs.list_pretrained()
    assert "mountaincar-medium-2d" in bundled
    for name in bundled:
        for f in ("decoder.safetensors", "decoder.json", "README.md"):
            assert f"latent_envs/pretrained/{name}/{f}" in names
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(wheel)],
                   check=True)
    code = ("import latent_envs, gymnasium as gym; print(latent_envs.__file__); "
            "env = gym.make('latent_envs/ReacherRadial-v0'); print(env.reset(seed=0)[0].shape); "
            "print(latent_envs.list_pretrained()); print(latent_envs.load_decoder('mountaincar-medium-2d'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=tmp_path,
                         env={**os.environ, "PYTHONPATH": str(target)}).stdout
    assert out.splitlines()[0].startswith(str(target))
    assert out.splitlines()[1] == "(6,)"
    assert out.splitlines()[2] == str(bundled)
    assert out.splitlines()[3] == "Decoder(mountaincar-medium, k=2, P=1185)"
