"""Summary of a mutmut 2 session in the current folder (its .mutmut-cache):
counts by outcome, the score (killed mutants over all tested ones; mutmut's
"suspicious" and "timeout" mutants failed the tests too, slowly) and the
diff of every survivor. Run by scripts/mutation.sh."""

import os
import sqlite3
import subprocess
import sys

module = sys.argv[1]
mutmut = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                      ".venv", "mutmut", "bin", "mutmut")
db = sqlite3.connect(".mutmut-cache")
rows = db.execute("SELECT Mutant.id, Mutant.status FROM Mutant JOIN Line ON Mutant.line = Line.id "
                  "JOIN SourceFile ON Line.sourcefile = SourceFile.id "
                  "WHERE SourceFile.filename = ? ORDER BY Mutant.id", (module,)).fetchall()
counts = {}
for _, status in rows:
    counts[status] = counts.get(status, 0) + 1
killed = counts.get("ok_killed", 0) + counts.get("ok_suspicious", 0) + counts.get("bad_timeout", 0)
tested = sum(n for s, n in counts.items() if s not in ("untested", "skipped"))
print(f"{module}: {len(rows)} mutants, " + ", ".join(f"{s} {n}" for s, n in sorted(counts.items())))
print(f"score: {killed} of {tested} killed ({100.0 * killed / max(tested, 1):.1f} %)")
for mid, status in rows:
    if status == "bad_survived":
        diff = subprocess.run([mutmut, "show", str(mid)], capture_output=True, text=True).stdout
        print(f"\n--- mutant {mid} ({status})\n{diff.strip()}")
