"""Fixtures of the DDS tests."""
import pytest

from rosgraph import Graph, isolate_domain


@pytest.fixture()
def graph():
    """A test node's graph on a ROS domain of this test's own, closed after it."""
    isolate_domain()
    g = Graph()
    yield g
    g.close()
