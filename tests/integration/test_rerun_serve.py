"""The Rerun live view's serve mode, as a process: it serves a web viewer and exits."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from tests.support.fleet import free_port
from tests.support.paths import ROOT

pytestmark = pytest.mark.timeout(60)


def test_serve_mode_serves_a_web_viewer_and_exits() -> None:
    # In a child process: the web viewer's server lives as long as its process.
    grpc_port, web_port = free_port(), free_port()
    script = textwrap.dedent(
        f"""
        import time, urllib.request
        from edge_server.rerun_view import RerunView
        view = RerunView("serve", grpc_port={grpc_port}, web_port={web_port})
        view.log_metrics({{"x": 1.0}}, stamp_ns=time.time_ns())
        assert urllib.request.urlopen("http://localhost:{web_port}/", timeout=10).status == 200
        assert view.url is not None and "{grpc_port}" in view.url
        view.close()
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
