"""``ganhead review OUT``: serve a run's folder on 127.0.0.1 so its review page's 3D view works.

Register with ``app.add_typer(review.app)``.
"""

from __future__ import annotations

import signal
from pathlib import Path

import typer

from pipeline.errors import UserError

app = typer.Typer()


@app.command(
    "review",
    short_help="Serve a run's review page (OUT/index.html) on this machine.",
    help="Serve OUT on 127.0.0.1 (read-only, no folder listings) until Ctrl-C, so that the review page's 3D view "
    "can read the glb files (browsers do not let a page opened from disk do that).",
)
def review(
    out: Path = typer.Argument(..., help="The folder of a `ganhead run` (holding index.html).", metavar="OUT"),
    port: int = typer.Option(8000, "--port", min=0, max=65535, help="Port on 127.0.0.1; 0 picks a free one."),
    open_browser: bool = typer.Option(False, "--open", help="Also open the page in the default browser."),
) -> None:
    from pipeline.delivery.review import REVIEW_FILE
    from pipeline.delivery.serve import make_server, server_url

    if not (out / REVIEW_FILE).is_file():
        raise UserError(f"{out}: no {REVIEW_FILE}; expected the folder of a `ganhead run` (ganhead run --out {out})")
    try:
        server = make_server(out, port)
    except OSError as err:
        raise UserError(f"--port {port}: cannot serve on 127.0.0.1:{port}: {err.strerror or err}") from None
    url = server_url(server) + REVIEW_FILE
    # Ctrl-C stops the server even when started from a shell that ignores SIGINT (background jobs, nohup)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    typer.echo(f"serving {out} at {url} (Ctrl-C stops)", err=False)
    if open_browser:
        import webbrowser

        webbrowser.open(url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
