"""`lerobot-dfx push` / `lerobot_dfx.hub.push`, tested at the huggingface_hub boundary (no network), on made-up folders
and on the shared tiny run (conftest.tiny_run)."""

from __future__ import annotations

import httpx
import pytest

from lerobot_dfx.cli import main
from lerobot_dfx.hub.push import ALLOW_PATTERNS, HubError, files_to_upload, push_folder

SECRET = "hf_secret_token_never_shown"


@pytest.fixture()
def folder(tmp_path):
    d = tmp_path / "run"
    (d / "base").mkdir(parents=True)
    for name in ("config.json", "model.safetensors", "policy_preprocessor.json", "README.md", "learning_curve.png",
                 "metrics.jsonl", "base/config.json", "base/model.safetensors", "model.safetensors.tmp", "notes.pkl"):
        (d / name).write_text("x")
    return d


@pytest.fixture(autouse=True)
def online(monkeypatch):
    import huggingface_hub.constants

    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", False)  # conftest sets HF_HUB_OFFLINE=1
    monkeypatch.delenv("HF_TOKEN", raising=False)


class FakeApi:
    """Records what an HfApi would have been asked to do."""

    def __init__(self, fail=None):
        self.calls, self.fail = [], fail

    def create_repo(self, repo_id, **kw):
        self.calls.append(("create_repo", repo_id, kw))
        if self.fail:
            raise self.fail
        return f"https://huggingface.co/{repo_id}"

    def create_branch(self, repo_id, **kw):
        self.calls.append(("create_branch", repo_id, kw))

    def upload_folder(self, **kw):
        self.calls.append(("upload_folder", kw["repo_id"], kw))
        import fnmatch
        from pathlib import Path

        root = Path(kw["folder_path"])
        sent = [p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()]
        kw["sent"] = sorted(p for p in sent if any(fnmatch.fnmatch(p, a) for a in kw["allow_patterns"])
                            and not any(fnmatch.fnmatch(p, i) for i in kw["ignore_patterns"]))

        class Commit:
            commit_url = f"https://huggingface.co/{kw['repo_id']}/commit/abc"

        return Commit()


def test_push_creates_the_repo_and_uploads_the_policy_files(folder, monkeypatch):
    monkeypatch.setattr("huggingface_hub.get_token", lambda: SECRET)
    api = FakeApi()
    url = push_folder(folder, "user/pusht_dsrl", private=True, revision="v1", commit_message="hi", api=api)
    assert url.endswith("/commit/abc")
    (c_name, c_repo, c_kw), (b_name, _, b_kw), (u_name, u_repo, u_kw) = api.calls
    assert (c_name, c_repo, c_kw["private"], c_kw["exist_ok"]) == ("create_repo", "user/pusht_dsrl", True, True)
    assert (b_name, b_kw["branch"]) == ("create_branch", "v1")
    assert (u_name, u_repo, u_kw["revision"], u_kw["commit_message"]) == ("upload_folder", "user/pusht_dsrl", "v1", "hi")
    assert u_kw["token"] == SECRET and c_kw["token"] == SECRET
    expected = ["README.md", "base/config.json", "base/model.safetensors", "config.json", "learning_curve.png",
                "metrics.jsonl", "model.safetensors", "policy_preprocessor.json"]
    assert u_kw["sent"] == expected == files_to_upload(folder)
    assert u_kw["allow_patterns"] == ALLOW_PATTERNS


def test_cli_push_with_hfapi_patched(folder, monkeypatch, capsys):
    from huggingface_hub import HfApi

    api = FakeApi()
    monkeypatch.setattr(HfApi, "create_repo", lambda self, repo_id, **kw: api.create_repo(repo_id, **kw))
    monkeypatch.setattr(HfApi, "upload_folder", lambda self, **kw: api.upload_folder(**kw))
    monkeypatch.setenv("HF_TOKEN", SECRET)
    assert main(["push", f"--folder={folder}", "--repo_id=user/run", "--private=true"]) == 0
    assert [c[0] for c in api.calls] == ["create_repo", "upload_folder"]  # no branch without --revision
    assert api.calls[0][2]["private"] is True and api.calls[1][2]["revision"] is None
    out = capsys.readouterr()
    assert "pushed 8 files" in out.out and "user/run" in out.out
    assert SECRET not in out.out + out.err
    assert all(SECRET not in p.read_text() for p in folder.rglob("*") if p.is_file())


def test_no_token_is_an_actionable_error(folder, monkeypatch, capsys):
    monkeypatch.setattr("huggingface_hub.get_token", lambda: None)
    api = FakeApi()
    with pytest.raises(HubError, match="hf auth login"):
        push_folder(folder, "user/run", api=api)
    assert api.calls == []
    assert main(["push", f"--folder={folder}", "--repo_id=user/run"]) == 2
    assert "no Hugging Face token found" in capsys.readouterr().err


def test_network_and_http_errors_are_actionable(folder, monkeypatch):
    from huggingface_hub.errors import HfHubHTTPError

    monkeypatch.setattr("huggingface_hub.get_token", lambda: SECRET)
    with pytest.raises(HubError, match="cannot reach the Hugging Face Hub") as err:
        push_folder(folder, "user/run", api=FakeApi(fail=httpx.ConnectError("Name or service not known")))
    assert SECRET not in str(err.value)
    request = httpx.Request("POST", "https://huggingface.co/api/repos/create")
    for status, text in ((401, "rejected the token"), (403, "write access")):
        fail = HfHubHTTPError("boom", response=httpx.Response(status, request=request))
        with pytest.raises(HubError, match=text):
            push_folder(folder, "org/run", api=FakeApi(fail=fail))


def test_offline_mode_and_bad_arguments(folder, monkeypatch, tmp_path):
    import huggingface_hub.constants

    monkeypatch.setattr("huggingface_hub.get_token", lambda: SECRET)
    with pytest.raises(HubError, match="repo_id must look like"):
        push_folder(folder, "no-namespace", api=FakeApi())
    with pytest.raises(HubError, match="does not exist"):
        push_folder(tmp_path / "missing", "user/run", api=FakeApi())
    (folder / "model.safetensors").unlink()
    with pytest.raises(HubError, match="model.safetensors missing"):
        push_folder(folder, "user/run", api=FakeApi())
    (folder / "model.safetensors").write_text("x")
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
    with pytest.raises(HubError, match="HF_HUB_OFFLINE"):
        push_folder(folder, "user/run", api=FakeApi())


def test_push_to_finetuned_is_the_library_entry(folder, monkeypatch):
    from lerobot_dfx.policies.finetuned import push_to_finetuned

    monkeypatch.setattr("huggingface_hub.get_token", lambda: SECRET)
    api = FakeApi()
    push_to_finetuned(folder, "user/run", private=False, api=api)
    assert api.calls[0][2]["private"] is False


def test_finetune_push_to_hub_checks_the_token_before_training_and_pushes_the_run(tiny_base_dir, tmp_path,
                                                                                  monkeypatch, capsys):
    import huggingface_hub
    from conftest import SHORT_EPISODES, tiny_args
    from huggingface_hub import HfApi

    out = tmp_path / "run"
    args = tiny_args(tiny_base_dir, out, steps=16) + ["--eval_every=16", SHORT_EPISODES, "--push_to_hub=true"]
    assert main(args) == 2 and "--repo_id" in capsys.readouterr().err  # no repo id: refused up front
    monkeypatch.setattr(huggingface_hub, "get_token", lambda: None)
    assert main(args + ["--repo_id=me/dfx-run"]) == 2
    assert "no Hugging Face token" in capsys.readouterr().err and not out.exists()  # nothing trained
    monkeypatch.setenv("HF_TOKEN", SECRET)
    monkeypatch.setattr(huggingface_hub, "get_token", lambda: SECRET)
    api = FakeApi()
    monkeypatch.setattr(HfApi, "create_repo", lambda self, repo_id, **kw: api.create_repo(repo_id, **kw))
    monkeypatch.setattr(HfApi, "upload_folder", lambda self, **kw: api.upload_folder(**kw))
    assert main(args + ["--repo_id=me/dfx-run", "--private=true"]) == 0
    (create, repo, kw), upload = api.calls[0], api.calls[-1]
    assert (create, repo, kw["private"]) == ("create_repo", "me/dfx-run", True)
    assert upload[0] == "upload_folder" and {"config.json", "model.safetensors", "README.md"} <= set(upload[2]["sent"])
    assert SECRET not in capsys.readouterr().out and all(SECRET not in p.read_text(errors="ignore")
                                                        for p in out.rglob("*.json"))


def test_a_real_run_folder_uploads_the_policy_and_keeps_its_resume_state_local(tiny_run):
    """On the shared tiny run: what `push` would send of a folder `finetune` wrote."""
    assert (tiny_run.dir / "checkpoints" / "latest.json").is_file() and (tiny_run.dir / "exploration.rrd").is_file()
    sent = files_to_upload(tiny_run.dir)
    for name in ("config.json", "model.safetensors", "policy_preprocessor.json", "base/config.json",
                 "base/model.safetensors", "README.md", "learning_curve.png", "metrics.jsonl", "train_config.json"):
        assert name in sent, name
    assert not {"run_config.json", "summary.json"} & set(sent)  # the local record: paths, tracker run
    assert not [f for f in sent if f.startswith("best/")]  # pushed on its own (--push_policy=best), or not
    assert not [f for f in sent if f.startswith("checkpoints/") or f.endswith(".rrd")]
