"""What every command that serves a page does around its server, once: the studio (``r2bc teach``), the study
(``r2bc study run``) and the deployment page (``r2bc deploy --studio``).

- Which addresses are this machine only (``is_loopback``), and whether a request's Host header names this
  machine at the server's port (``host_names_this_machine``: a page elsewhere that resolves a name of its own
  to 127.0.0.1 — DNS rebinding — is refused).
- The address a link names (``origin``: a server bound to every interface is reached here at 127.0.0.1).
- What is printed when the page is up (``announce``): beyond loopback a loud warning of who can reach it, then
  the command's line and the link; the browser opened when asked.
"""

from __future__ import annotations

import sys
from typing import Optional

LOOPBACK = ("127.0.0.1", "localhost", "::1")
_HOST_HEADER_NAMES = ("127.0.0.1", "localhost", "[::1]")  # as a Host header spells them


def is_loopback(host: str) -> bool:
    return host in LOOPBACK


def host_names_this_machine(header: Optional[str], bind_host: str, port: int) -> bool:
    """A request's Host header is acceptable: any, when the server listens beyond loopback (the token is then
    the guard); else one of this machine's loopback names at the server's port."""
    if not header:
        return False
    if not is_loopback(bind_host):
        return True
    return header in {f"{name}:{port}" for name in _HOST_HEADER_NAMES}


def origin(bind_host: str, port: int) -> str:
    host = "127.0.0.1" if bind_host in ("0.0.0.0", "::") else bind_host
    return f"http://[{host}]:{port}" if ":" in host else f"http://{host}:{port}"  # an IPv6 address in brackets


def announce(bind_host: str, line: str, url: str, who: str, open_browser: bool = False) -> None:
    """The page is up: the warning beyond loopback (``who``: what anyone with the link could do, and whom to
    give it), the command's ``line``, then ``open URL`` (what tests and scripts read), the browser if asked."""
    if not is_loopback(bind_host):
        print("\n" + "!" * 78 + f"\nWARNING: this listens on {bind_host}: {who}\n" + "!" * 78, file=sys.stderr)
    print(line)
    print(f"open {url}", flush=True)
    if open_browser:
        import webbrowser

        webbrowser.open(url)
