"""The flight-controller software: control, estimation, navigation, commander, MAVLink.

The configuration package is imported first: section dataclasses of some subpackages
(``navigation.config``, ``failsafe_config``) are part of the schema, and importing them before the
schema would otherwise be an import cycle.
"""

import autopilot.configuration  # noqa: F401  (import order, see above)
