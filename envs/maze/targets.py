"""A touch-activated target sphere whose contact check is vectorised with numpy.

``dm_control.locomotion.props.target_sphere.TargetSphere`` checks activation
after every physics substep with a Python loop over ``physics.data.contact``;
with a goal, several apples and tens of substeps per agent step that loop is
most of the step time. ``VectorisedTargetSphere`` computes the same predicate
over the contact arrays at once: the target is activated iff some current
contact involves its geom (and, if ``specific_collision_geom_ids`` is given, one
of those geoms). Everything else (appearance, reset, activation state and the
point in time it is evaluated) is inherited, so episodes are identical.
"""

from __future__ import annotations

import numpy as np
from dm_control.locomotion.props import target_sphere


class VectorisedTargetSphere(target_sphere.TargetSphere):
    """Drop-in ``TargetSphere`` with an O(1)-Python-calls activation check."""

    def _update_activation(self, physics) -> None:
        if self._activated:
            return
        ncon = physics.data.ncon
        if ncon == 0:
            return
        pairs = physics.data.contact.geom[:ncon]  # int [ncon, 2]: (geom1, geom2)
        touches = (pairs == self._geom_id).any(axis=1)
        if self._specific_collision_geom_ids:
            specific = np.isin(pairs, list(self._specific_collision_geom_ids)).any(axis=1)
            touches &= specific
        if touches.any():
            self._activated = True
            physics.bind(self._material).rgba[-1] = 0
