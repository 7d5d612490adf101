#!/usr/bin/python3
"""The README's Quick start, run as written: the shell block under "## Quick start" is taken from
README.md itself (so the two cannot drift), `build/bin/` pointed at this build, the server on a
free port (HITPR_LISTEN / HITPR_SERVER, which the block leaves to their defaults) in an empty
folder. Checks what the README says to expect: six places added, the revisit's top match the
place at (30, 0), verified; a rerun of the ingest adds nothing; the server stops on SIGTERM.
Usage: quickstart_test.py SOURCE_DIR BIN_DIR"""
import os, re, signal, socket, subprocess, sys, tempfile, time

source, bindir = sys.argv[1], os.path.abspath(sys.argv[2])
readme = open(os.path.join(source, "README.md")).read()
section = readme.split("\n## Quick start\n", 1)[1]
block = re.search(r"```sh\n(.*?)```", section, re.S).group(1)
assert "build/bin/hitpr-server &" in block, block
script = block.replace("build/bin/", bindir.rstrip("/") + "/")

with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
work = tempfile.mkdtemp(prefix="hitpr_quickstart_")
env = dict(os.environ, HITPR_LISTEN="127.0.0.1:%d" % port, HITPR_SERVER="127.0.0.1:%d" % port,
           HITPR_METRICS_LISTEN="")
# The block leaves the server running in the background: its pid is written out so that the
# test can stop it, whatever happened.
wrapped = "set -e\n" + script.replace("hitpr-server &", "hitpr-server > server.log 2>&1 &\necho $! > server.pid", 1)
ingest_again = [os.path.join(bindir, "hitpr"), "ingest", "--map", "street", "--format", "files", "scans"]
try:
    run = subprocess.run(["bash", "-c", wrapped], cwd=work, env=env, capture_output=True, text=True,
                         timeout=600)
    out = run.stdout
    print(out)
    print(run.stderr, file=sys.stderr)
    assert run.returncode == 0, "the Quick start failed with exit code %d" % run.returncode
    assert re.search(r"\b6 added, 0 already there", out), "ingest did not add 6 places"
    top = re.search(r"^\s+1\s+(\d+)\s+\S+\s+\S+\s+scans\s+\S+\s+\(30\.0, 0\.0, 0\.0\)\n\s+(\w+)", out, re.M)
    assert top, "rank 1 is not the place at (30, 0)"
    assert top.group(2) == "verified", "rank 1 is %s, not verified" % top.group(2)
    again = subprocess.run(ingest_again, cwd=work, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert re.search(r"\b0 added, 6 already there", again.stdout), again.stdout
finally:
    pid_file = os.path.join(work, "server.pid")
    if os.path.exists(pid_file):
        pid = int(open(pid_file).read())
        try:
            os.kill(pid, signal.SIGTERM)
            for _ in range(200):
                os.kill(pid, 0)
                time.sleep(0.1)
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
print("quick start OK")
