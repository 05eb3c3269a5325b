"""python -m bench: the benchmarks, each a module of this folder.

python -m bench                  list them, with what each measures
python -m bench NAME [ARGS]      run one (``python -m bench NAME --help`` for its arguments)
python -m bench report           write bench/RESULTS.md from bench/results/*.json
"""

from __future__ import annotations

import runpy
import sys

from bench.report import benchmarks, write_report


def main(argv: list[str]) -> int:
    names = benchmarks()
    if not argv or argv[0] in ("-h", "--help", "list"):
        print(__doc__.strip() + "\n")
        for name, what in names.items():
            print(f"  {name}\n      {what}")
        return 0
    if argv[0] == "report":
        path = write_report()
        print(f"wrote {path}")
        return 0
    if argv[0] not in names:
        print(f"bench: no benchmark {argv[0]!r}; `python -m bench` lists them", file=sys.stderr)
        return 2
    sys.argv = [f"bench/{argv[0]}.py", *argv[1:]]
    runpy.run_module(f"bench.{argv[0]}", run_name="__main__", alter_sys=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
