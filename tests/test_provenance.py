"""The report's provenance names the newest commit that changed code, parameters or inputs,
so committing the dvc.lock that a `dvc repro` wrote (or docs) leaves the report, and so that
dvc.lock, unchanged."""
import subprocess

from pipeline.report.provenance import collect


def _git(repo, *args):
    subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True,
                   env={"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t",
                        "GIT_COMMITTER_EMAIL": "t@t", "GIT_AUTHOR_DATE": "2026-12-01T00:00:00Z",
                        "GIT_COMMITTER_DATE": "2026-12-01T00:00:00Z", "PATH": "/usr/bin:/bin"})


def _head(repo):
    return subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True,
                          text=True, check=True).stdout.strip()


def test_a_commit_of_dvc_lock_or_docs_does_not_change_the_commit_shown(tmp_path, monkeypatch):
    monkeypatch.delenv("SOURCE_DATE_EPOCH", raising=False)
    _git(tmp_path, "init", "-q")
    (tmp_path / "pipeline").mkdir()
    (tmp_path / "pipeline" / "code.py").write_text("x = 1\n")
    _git(tmp_path, "add", "pipeline/code.py")
    _git(tmp_path, "commit", "-q", "-m", "code")
    code = _head(tmp_path)
    kw = dict(repo_dir=tmp_path, params_path="params.yaml", params={}, params_sha256="0",
              files=[], inventory=None, command="aircap report")
    first = collect(**kw)
    (tmp_path / "dvc.lock").write_text("stages: {}\n")
    (tmp_path / "README.md").write_text("docs\n")
    _git(tmp_path, "add", "dvc.lock", "README.md")
    _git(tmp_path, "commit", "-q", "-m", "lock")
    assert _head(tmp_path) != code
    second = collect(**kw)
    assert first["commit"] == second["commit"] == code
    assert first["built"] == second["built"] == "2026-12-01T00:00:00Z"
    (tmp_path / "pipeline" / "code.py").write_text("x = 2\n")
    _git(tmp_path, "commit", "-q", "-am", "more code")
    assert collect(**kw)["commit"] == _head(tmp_path)


def test_the_platform_shown_does_not_depend_on_the_kernel_release(tmp_path, monkeypatch):
    """Two machines with other kernels build the same report bytes (else a fresh clone's
    `make run` on another machine changes dvc.lock): the kernel release is not shown."""
    import platform

    kw = dict(repo_dir=tmp_path, params_path="params.yaml", params={}, params_sha256="0",
              files=[], inventory=None, command="aircap report")
    monkeypatch.setattr(platform, "release", lambda: "6.18.44-one-machine")
    first = collect(**kw)["platform"]
    monkeypatch.setattr(platform, "release", lambda: "6.1.0-another-machine")
    second = collect(**kw)["platform"]
    assert first == second
    assert "machine" not in first and platform.machine() in first
