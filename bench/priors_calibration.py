"""Leave-one-out calibration of the continuous priors on the YCB reference data.

Seeds a fresh SQLite store and prints ``ipalm.benchmark.calibration``'s table: per property
and case (own / pooled / ancestor, and all), the objects, the coverage of the central 50 % and
90 % intervals, the mean log predictive density and the 10-bin PIT histogram.

    python bench/priors_calibration.py
"""

from __future__ import annotations

import tempfile

from ipalm.benchmark.calibration import calibration
from ipalm.graph.registry import open_store
from ipalm.priors.seed import seed_reference_data


def main() -> None:
    """Seed a store, compute every leave-one-out outcome and print the table."""
    root = tempfile.mkdtemp(prefix="ipalm-calibration-")
    store = open_store(f"sqlite:///{root}/ipalm.db", f"{root}/files")
    store.setup()
    seed_reference_data(store)
    rows = calibration(store)
    store.close()
    print(f"{'property':<8} {'case':<9} {'n':>3} {'cov50':>6} {'cov90':>6} {'mlpd':>7}  PIT bins")
    for r in rows:
        print(
            f"{r.property:<8} {r.case:<9} {r.n:>3} {r.coverage_50:>6.1%} {r.coverage_90:>6.1%}"
            f" {r.mean_log_density:>7.2f}  " + " ".join(f"{h:>2d}" for h in r.pit_histogram)
        )


if __name__ == "__main__":
    main()
