"""The companion service of ``selfosc-mav serve``: holds the vehicle link, serves the web page and the JSON API
that start, watch and stop tunes (the same :func:`selfosc_mav.tune.tune` as the command line), and lists the
runs and backups of the out folder, with restore.

Modules: :mod:`~selfosc_mav.service.app` (HTTP), :mod:`~selfosc_mav.service.runs` (one run at a time, events),
:mod:`~selfosc_mav.service.status` (the held link, reconnects, status), :mod:`~selfosc_mav.service.history`
(runs and backups on disk), :mod:`~selfosc_mav.service.restoring`, :mod:`~selfosc_mav.service.options`,
:mod:`~selfosc_mav.service.tap` (the Stop), :mod:`~selfosc_mav.service.events`. The page itself is
``static/`` (HTML, JS, CSS).
"""
