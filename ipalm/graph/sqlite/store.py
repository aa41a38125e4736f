"""The SQLite backend: the whole ``GraphStore`` on one SQLite file, assembled from its concerns."""

from __future__ import annotations

from ipalm.graph.sqlite.accounts import SQLiteAccounts
from ipalm.graph.sqlite.benchmark import SQLiteBenchmark
from ipalm.graph.sqlite.grasps import SQLiteGrasps
from ipalm.graph.sqlite.grippers import SQLiteGrippers
from ipalm.graph.sqlite.measurements import SQLiteMeasurements
from ipalm.graph.sqlite.objects import SQLiteObjects
from ipalm.graph.sqlite.statistics import SQLiteStatistics
from ipalm.graph.sqlite.vocabulary import SQLiteVocabulary


class SQLiteStore(
    SQLiteAccounts,
    SQLiteVocabulary,
    SQLiteObjects,
    SQLiteMeasurements,
    SQLiteGrasps,
    SQLiteGrippers,
    SQLiteBenchmark,
    SQLiteStatistics,
):
    """The graph on one SQLite file."""
