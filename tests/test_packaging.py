import os
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_ships_the_catalogue_and_works_installed(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(tmp_path / "dist")], check=True)
    (wheel,) = (tmp_path / "dist").glob("latent_envs-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    for family in ("mountaincar", "reacher", "hopper", "halfcheetah"):
        assert f"latent_envs/tasks/{family}.json" in names
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(wheel)],
                   check=True)
    code = ("import latent_envs, gymnasium as gym; print(latent_envs.__file__); "
            "env = gym.make('latent_envs/ReacherRadial-v0'); print(env.reset(seed=0)[0].shape)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=tmp_path,
                         env={**os.environ, "PYTHONPATH": str(target)}).stdout
    assert out.splitlines()[0].startswith(str(target))
    assert out.splitlines()[1] == "(6,)"
