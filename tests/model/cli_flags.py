#!/usr/bin/python3
"""hitpr-model's flags: every flag `hitpr-model --help` documents for a command is accepted by
that command (fed to it with --check-args, which parses against the command's own table and
runs nothing) and read back, and a flag it does not document is refused with the flag named.
Usage: cli_flags.py HITPR_MODEL_BINARY"""
import re, subprocess, sys

binary = sys.argv[1]
commands = ["info", "bench", "eval", "embed", "average", "derive", "plot-log", "train"]
usage = subprocess.run([binary, "--help"], capture_output=True, text=True).stderr
sections, current = {}, None
for line in usage.splitlines():
    m = re.match(r"^  (%s)\b" % "|".join(map(re.escape, commands)), line)
    if m:
        current = m.group(1)
        sections[current] = ""
    elif line.startswith("configurations:"):
        current = None
    if current:
        sections[current] += line + "\n"
assert set(sections) == set(commands), sorted(sections)

failures = []
for command, text in sections.items():
    switches = sorted(set(re.findall(r"\[(--[a-z0-9-]+)\]", text)))
    options = sorted(set(re.findall(r"(--[a-z0-9-]+)", text)) - set(switches))
    args = [binary, command, "--check-args"] + switches
    for o in options:
        args += [o, "1"]
    r = subprocess.run(args, capture_output=True, text=True)
    if r.returncode != 0:
        failures.append("%s refuses a documented flag: %s" % (command, r.stderr.strip().splitlines()[0]))
        continue
    for o in options:
        if "%s 1" % o not in r.stdout:
            failures.append("%s does not read back %s" % (command, o))
    refused = subprocess.run([binary, command, "--check-args", "--no-such-flag", "1"],
                             capture_output=True, text=True)
    if refused.returncode == 0 or "takes no option --no-such-flag" not in refused.stderr:
        failures.append("%s accepts an undocumented flag" % command)
    print("%-9s %2d options, %d switches accepted" % (command, len(options), len(switches)))

# The flag that was documented and read but refused before the table.
r = subprocess.run([binary, "derive", "--check-args", "--codebook-restarts", "2"], capture_output=True, text=True)
if r.returncode != 0:
    failures.append("derive refuses --codebook-restarts")
if failures:
    print("\n".join(failures))
    sys.exit(1)
print("every documented flag accepted")
