"""The toolkit's error types: one base, :class:`UavtrackError`, for every mistake a user can make.

``except uavtrack.UavtrackError`` catches every error the command line reports as one line (bad
configuration, missing or damaged files, a missing optional package, a run that had to stop).
Each subclass also derives from the built-in exception that fits, so code that already catches
``ValueError``, ``FileNotFoundError`` or ``ImportError`` keeps working::

    UavtrackError
    ├── ConfigError(ValueError)            a configuration value is wrong
    │   └── ScenarioNotFoundError(FileNotFoundError)
    ├── StorageError(ValueError)           a file cannot be written or read (uavtrack.sim.results.io)
    │   └── ResultsError                   a run directory (uavtrack.sim.results.run_result)
    │       └── ResultsNotFoundError(FileNotFoundError)   (uavtrack.sim.results.run_result)
    ├── SchemaError(ValueError)            arrays that do not fit the result schema
    ├── CampaignError(ValueError)          a campaign cannot be planned, resumed or run
    │   └── CampaignNotFoundError(FileNotFoundError)
    ├── MissingDependency(ImportError)     an optional package (an extra) is not installed
    └── RunAborted(RuntimeError)           a run stopped early (uavtrack.sim.closed_loop.watch)

``str(err)`` is always one line per problem. The "not found" errors list ``FileNotFoundError``
first among their bases, so that they are built (and unpickled, also by tblib, which Dask uses)
as the ``OSError`` they are.
"""
from __future__ import annotations


class UavtrackError(Exception):
    """Base of every error the toolkit raises for a user's mistake or a run that cannot go on.

    ``str(err)`` is one line per problem, naming what was wrong, where, and what is allowed.
    """

    @property
    def problems(self) -> list[str]:
        """The individual problem lines."""
        return str(self).splitlines()


class ConfigError(UavtrackError, ValueError):
    """A user configuration value is wrong.

    ``str(err)`` is one line per problem, each naming where (file, table, field), the value and
    what is allowed, e.g.::

        examples/two_uavs.toml: [uav.1] w_max = -0.35: must be a finite number > 0
    """


class ScenarioNotFoundError(FileNotFoundError, ConfigError):
    """A scenario file (or bundled example) that does not exist."""


class MissingDependency(UavtrackError, ImportError):
    """A feature needs a package that is not installed; ``str(err)`` says which and how to get it
    (the ``pip install 'uavtrack[extra]'`` line)."""

