"""``gcs-web``: the live view in the browser and replay of a .tlog (issue 23).

Modules: :mod:`gcs_tools.web.server` (the aiohttp process, its routes and CLI),
:mod:`gcs_tools.web.live` (one MAVLink link thread per vehicle, the fleet),
:mod:`gcs_tools.web.model` (what the page shows of a vehicle, from its messages: pure),
:mod:`gcs_tools.web.actions` (arm, take off, mission, land, weather, failures),
:mod:`gcs_tools.web.replay` (a .tlog into the same model). The page is ``static/``: glue in
``app.js`` over three.js (3-D) and uPlot (time plots), both shipped in ``static/vendor/``
(``scripts/vendor-web.sh``).
"""
