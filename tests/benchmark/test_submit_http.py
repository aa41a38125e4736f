"""``ipalm bench submit`` over HTTP reaches the resolver: its multipart request carries the
header the server's CSRF check asks for."""

from __future__ import annotations

from pathlib import Path

from ipalm.graph.store import GraphStore
from ipalm.schema import auth
from tests.cli_runner import run_ipalm
from tests.live_server import serve_in_thread


def test_bench_submit_passes_the_csrf_check(bare_store: GraphStore, tmp_path: Path) -> None:
    bare_store.setup()
    bare_store.create_user("alice", "a@example.org", "CTU")
    token = auth.new_token()
    bare_store.create_token("alice", auth.token_hash(token), "t")
    entry = tmp_path / "entry.csv"
    entry.write_text("object,mass\nycb/011_banana,0.12\n", encoding="utf-8")
    with serve_in_thread(bare_store.url, tmp_path / "files") as base:
        result = run_ipalm(
            "bench", "submit", str(entry), "--task", "no-such-task", "--setup", "s",
            "--algorithm", "https://x.org/a", "--modality", "depth",
            "--server", base, "--token", token,
        )  # fmt: skip
    assert result.returncode == 1
    assert "Preflight" not in result.stderr, result.stderr
    assert "no-such-task" in result.stderr, result.stderr
