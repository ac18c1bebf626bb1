"""A run folder the learner cannot write, and an --init-model file that is no model: one clear line, exit 2.

The cases that need another user or a mount namespace run `python -m learner` as a process; the
others call the learner's `main` in this process (one of them also as a command). Permissions are
not checked for root, so a read-only folder is tried as an unprivileged user (`unshare --map-user`,
a user namespace) when the tests run as root; a read-only mount is a tmpfs mounted read-only in a
user and mount namespace (`unshare -rm`). Cases that need what the machine does not allow are
skipped, saying why.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
import zipfile

import pytest
import torch

from common.arena.observation import layout_for
from common.config import Config
from common.network import build_q_network, save_model
from learner.__main__ import main
from learner.checkpoint import save_checkpoint


def _unshare_works(*flags: str) -> bool:
    if shutil.which("unshare") is None:
        return False
    return subprocess.run(["unshare", *flags, "true"], capture_output=True, timeout=30).returncode == 0


AS_USER = ["unshare", "--user", "--map-user=1000", "--map-group=1000"] if os.geteuid() == 0 else []
needs_user = pytest.mark.skipif(bool(AS_USER) and not _unshare_works(*AS_USER[1:]),
                                reason="root ignores permissions, and no user namespace is allowed here")
needs_mount = pytest.mark.skipif(not _unshare_works("-rm"), reason="no user and mount namespace allowed here")


def _learner(*argv: str, wrap: tuple[str, ...] = (), shell: str | None = None) -> subprocess.CompletedProcess:
    """Run the learner (with `shell`: a shell line in which "LEARNER" is the learner's command)."""
    command = [sys.executable, "-m", "learner", "--num-actors", "1", *argv]
    if shell is not None:
        command = ["sh", "-c", shell.replace("LEARNER", " ".join(command))]
    return subprocess.run([*wrap, *command], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": os.getcwd()})


def _in_process(capsys, *argv: str) -> subprocess.CompletedProcess:
    """The learner's `main` called here: its exit code and what it printed."""
    code = main(["--num-actors", "1", *argv])
    captured = capsys.readouterr()
    return subprocess.CompletedProcess(argv, code, captured.out, captured.err)


def _one_clear_line(done: subprocess.CompletedProcess, *expected: str) -> None:
    assert done.returncode == 2, done.stdout + done.stderr
    assert "Traceback" not in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert done.stderr.startswith("error: ") and all(e in done.stderr for e in expected), done.stderr
    assert "listening on" not in done.stdout  # nothing started


def _run_folder(path) -> None:
    """A run folder with its config and one good checkpoint (for --resume)."""
    path.mkdir(parents=True)
    config = Config()
    config.learner.run_dir = str(path)
    (path / "config.toml").write_text(config.to_toml())
    save_checkpoint(path, {"learner": {}, "counters": {"updates": 1}}, updates=1)


def test_a_file_as_run_folder(tmp_path):
    (tmp_path / "run").write_text("not a folder")
    _one_clear_line(_learner("--run-dir", str(tmp_path / "run")), f"run folder {tmp_path / 'run'} is a file")


def test_a_run_folder_below_a_file(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    _one_clear_line(_in_process(capsys, "--run-dir", str(tmp_path / "file" / "run")),
                    "cannot be written: Not a directory")


def test_a_file_where_the_checkpoints_go(tmp_path, capsys):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "checkpoints").write_text("")
    _one_clear_line(_in_process(capsys, "--run-dir", str(tmp_path / "run")), "checkpoints is a file, not a folder")


def test_resume_of_a_file(tmp_path, capsys):
    (tmp_path / "run").write_text("")
    _one_clear_line(_in_process(capsys, "--resume", str(tmp_path / "run")), "no config.toml there")


@needs_user
@pytest.mark.parametrize("where", ["run", "parent"])
def test_a_read_only_run_folder_or_parent(tmp_path, where):
    folder = tmp_path / "ro"
    folder.mkdir()
    run_dir = folder if where == "run" else folder / "run"
    folder.chmod(0o555)
    try:
        done = _learner("--run-dir", str(run_dir), wrap=tuple(AS_USER))
        _one_clear_line(done, "cannot be written: Permission denied")
    finally:
        folder.chmod(0o755)


@needs_user
def test_resume_of_a_read_only_run_folder(tmp_path):
    _run_folder(tmp_path / "run")
    (tmp_path / "run").chmod(0o555)
    try:
        _one_clear_line(_learner("--resume", str(tmp_path / "run"), wrap=tuple(AS_USER)), "Permission denied")
    finally:
        (tmp_path / "run").chmod(0o755)


@needs_mount
def test_a_run_folder_on_a_read_only_mount(tmp_path):
    mount = tmp_path / "mnt"
    mount.mkdir()
    done = _learner("--run-dir", str(mount / "run"), wrap=("unshare", "-rm"),
                    shell=f"mount -t tmpfs -o size=1m,ro tmpfs {mount} && LEARNER")
    _one_clear_line(done, "cannot be written: Read-only file system")


@needs_mount
def test_resume_on_a_read_only_mount(tmp_path):
    _run_folder(tmp_path / "mnt" / "run")
    mount = tmp_path / "mnt"
    done = _learner("--resume", str(mount / "run"), wrap=("unshare", "-rm"),
                    shell=f"mount --bind -o ro {mount} {mount} && LEARNER")
    _one_clear_line(done, "cannot be written: Read-only file system")


# ---- --init-model ---------------------------------------------------------------------------------
def _not_models(tmp_path):
    text, noise, archive, objects, checkpoint, semantic, dueling = (tmp_path / n for n in (
        "text.pt", "noise.pt", "archive.pt", "objects.pt", "checkpoint.pt", "semantic-only.pt", "dueling.pt"))
    text.write_text("hello, I am not a model\n")
    noise.write_bytes(os.urandom(4096))
    with zipfile.ZipFile(archive, "w") as z:
        z.writestr("a.txt", "a zip archive, not a torch file")
    torch.save({"state_dict": {}, "metadata": {"layout": zipfile.ZipInfo("x")}}, objects)  # not plain data
    torch.save({"learner": {}, "counters": {}}, checkpoint)  # a checkpoint, not a model
    config = Config()
    layout = layout_for("semantic", config.arena.num_beams, True)
    save_model(semantic, build_q_network(layout, config.network), {"layout": layout, "stage": "semantic"})
    static = layout_for("static", config.arena.num_beams, False)
    save_model(dueling, build_q_network(static, dataclasses.replace(config.network, dueling=True)),
               {"layout": static, "stage": "static"})
    return [
        (text, "is not a model file"), (noise, "is not a model file"), (archive, "is not a loadable arenaz model"),
        (objects, "holds more than tensors and plain data"), (checkpoint, "is not an arenaz model"),
        (semantic, "has layout beams360+goal+semantic, this run trains beams360+goal"),
        (tmp_path, "Is a directory"), (tmp_path / "missing.pt", "No such file"),
        (dueling, "is a dueling network, this run's is not; pass --set network.dueling=true"),
    ]


@pytest.mark.parametrize("case", range(9))
def test_init_model_that_is_not_a_model_is_one_clear_line_before_anything_starts(tmp_path, capsys, case):
    path, reason = _not_models(tmp_path)[case]
    run_dir = tmp_path / "run"
    assert main(["--stage", "static", "--run-dir", str(run_dir), "--init-model", str(path)]) == 2
    captured = capsys.readouterr()
    _one_clear_line(subprocess.CompletedProcess([], 2, captured.out, captured.err), f"--init-model {path}", reason)
    assert not run_dir.exists()


def test_init_model_that_is_not_a_model_as_a_command(tmp_path):
    path, reason = _not_models(tmp_path)[1]
    done = _learner("--stage", "static", "--run-dir", str(tmp_path / "run"), "--init-model", str(path))
    _one_clear_line(done, f"--init-model {path}", reason)
    assert not (tmp_path / "run").exists()
