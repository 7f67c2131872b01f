"""examples/lqr.py's law, made to fail as RTG_BAD_LAW says, for the test
that a failing Python controller is handled like any controller
(tests/tests/python_law.rs): ``raises:N`` raises at the N-th sample,
``stalls:N`` never returns from it, ``garbage:N`` commands 5 m, far past
the travel, from it on, ``nan:N`` returns NaN (which rtg.loop refuses to
send, failing the service)."""

import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

from lqr import Lqr  # noqa: E402

from rtg.loop import serve  # noqa: E402


class BadLaw(Lqr):
    def __init__(self, design):
        super().__init__(design)
        how, at = os.environ["RTG_BAD_LAW"].split(":")
        self.how, self.at, self.n = how, int(at), 0

    def update(self, x):
        self.n += 1
        if self.n >= self.at:
            if self.how == "raises":
                raise RuntimeError(f"a bug in the law at sample {self.n}")
            if self.how == "stalls":
                while True:
                    time.sleep(3600)
            if self.how == "garbage":
                return 5.0
            if self.how == "nan":
                return float("nan")
        return super().update(x)


if __name__ == "__main__":
    sys.exit(serve(BadLaw))
