"""The one error type for a user's configuration mistake."""
from __future__ import annotations


class ConfigError(ValueError):
    """A user configuration value is wrong.

    ``str(err)`` is one line per problem, each naming where (file, table, field), the value and
    what is allowed, e.g.::

        examples/two_uavs.toml: [uav.1] w_max = -0.35: must be a finite number > 0
    """

    @property
    def problems(self) -> list[str]:
        """The individual problem lines."""
        return str(self).splitlines()
