"""Result files say which code computed them (``code_version``)."""

import subprocess

from torchrl_jepa.experiment.provenance import checkout_version, code_version


def _git(root, *args):
    subprocess.run(["git", "-C", str(root), *args], check=True, capture_output=True)


def test_a_checkout_gives_its_commit_and_whether_the_code_is_changed(tmp_path):
    (tmp_path / "torchrl_jepa").mkdir()
    (tmp_path / "notes.md").write_text("a\n")
    code = tmp_path / "torchrl_jepa" / "x.py"
    code.write_text("A = 1\n")
    _git(tmp_path, "init", "-q")
    _git(tmp_path, "add", ".")
    _git(tmp_path, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "c")
    head = subprocess.run(
        ["git", "-C", str(tmp_path), "rev-parse", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    clean = checkout_version(tmp_path)
    assert clean["commit"] == head and len(head) == 40 and clean["dirty"] is False
    (tmp_path / "notes.md").write_text("b\n")  # not code: still clean
    (tmp_path / "new.py").write_text("")  # untracked: still clean
    assert checkout_version(tmp_path)["dirty"] is False
    code.write_text("A = 2\n")
    assert checkout_version(tmp_path) == {**clean, "dirty": True}


def test_outside_a_checkout_there_is_no_commit(tmp_path):
    assert checkout_version(tmp_path)["commit"] is None
    assert checkout_version(tmp_path)["dirty"] is None
    assert set(code_version()) == {"package", "commit", "dirty"}
