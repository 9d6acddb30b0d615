"""One page launcher (r2bc.web.launch) for the studio, the study and the deployment page."""

from pathlib import Path

from r2bc.web.launch import announce, host_names_this_machine, origin

SRC = Path(__file__).resolve().parents[1] / "src" / "r2bc"


def test_beyond_loopback_every_page_warns_and_prints_its_link(capsys):
    announce("127.0.0.1", "r2bc deploy: navigation via the sim link", "http://127.0.0.1:1/?token=t", "x")
    quiet = capsys.readouterr()
    assert quiet.err == "" and quiet.out.splitlines() == ["r2bc deploy: navigation via the sim link",
                                                          "open http://127.0.0.1:1/?token=t"]
    announce("0.0.0.0", "r2bc deploy: navigation via the sim link", "http://127.0.0.1:1/?token=t",
             "anyone on this network who has the link can take over the robots.")
    loud = capsys.readouterr()
    assert "WARNING: this listens on 0.0.0.0: anyone on this network" in loud.err
    assert loud.out.endswith("open http://127.0.0.1:1/?token=t\n")


def test_the_host_header_must_name_this_machine_unless_it_listens_beyond_it():
    assert host_names_this_machine("127.0.0.1:8765", "127.0.0.1", 8765)
    assert host_names_this_machine("localhost:8765", "127.0.0.1", 8765)
    assert not host_names_this_machine("evil.example:8765", "127.0.0.1", 8765)  # DNS rebinding
    assert not host_names_this_machine("127.0.0.1:9999", "127.0.0.1", 8765)
    assert not host_names_this_machine(None, "127.0.0.1", 8765)
    assert host_names_this_machine("192.168.1.5:8765", "0.0.0.0", 8765)
    assert origin("0.0.0.0", 8765) == "http://127.0.0.1:8765" and origin("::1", 1) == "http://[::1]:1"


def test_no_other_module_keeps_its_own_copy_of_the_loopback_check():
    copies = [p.relative_to(SRC) for p in SRC.rglob("*.py") if p.name != "launch.py"
              and ('"localhost", "::1"' in p.read_text() or "webbrowser" in p.read_text())]
    assert not copies, f"use r2bc.web.launch: {copies}"
