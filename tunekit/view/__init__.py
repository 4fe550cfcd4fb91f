"""``tunekit view``: the bench operator's page, live while a unit is tuned or a policy trains.

- ``feed.Feed``: what the page shows, fed by a procedure's events (``tunekit.events.watching``)
  without ever blocking it, or by a source;
- ``sources``: a run folder, an apply or production folder, a bench journal, read (and followed)
  as the same events; traces read from the journal's Touchstone files when the page asks;
- ``server.ViewServer``: ``http.server`` with Server-Sent Events, GET only, 127.0.0.1 by default;
- ``live``: ``live_view()`` around a procedure in this process (``--view``), ``FolderView`` of a path;
- ``static/``: the page (plotly.js from the installed ``plotly`` package; nothing from the internet).

The package sits above ``experiment`` (it reads run folders and apply records) and below the
commands; nothing below it imports it.
"""
