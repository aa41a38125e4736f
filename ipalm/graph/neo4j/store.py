"""The Neo4j backend: the whole ``GraphStore`` on a Neo4j 5 database, from its concerns."""

from __future__ import annotations

from ipalm.graph.neo4j.accounts import Neo4jAccounts
from ipalm.graph.neo4j.benchmark import Neo4jBenchmark
from ipalm.graph.neo4j.grasps import Neo4jGrasps
from ipalm.graph.neo4j.grippers import Neo4jGrippers
from ipalm.graph.neo4j.measurements import Neo4jMeasurements
from ipalm.graph.neo4j.objects import Neo4jObjects
from ipalm.graph.neo4j.statistics import Neo4jStatistics
from ipalm.graph.neo4j.vocabulary import Neo4jVocabulary
from ipalm.graph.neo4j.warmup import warm_up


class Neo4jStore(
    Neo4jAccounts,
    Neo4jVocabulary,
    Neo4jObjects,
    Neo4jMeasurements,
    Neo4jGrasps,
    Neo4jGrippers,
    Neo4jBenchmark,
    Neo4jStatistics,
):
    """The graph in a Neo4j 5 database (``neo4j://`` or ``bolt://``, ``?database=name``)."""

    def warm_up(self) -> float:
        """Plan the statements of an upload (rolled back) and of the hot reads."""
        return warm_up(self)
