"""The interactive explorer: a local web app for walking an exploration space in real time.

``make_server(space, host, port)`` makes its server (``shapespace explore`` runs it; its
``url`` carries the per-launch token the API requires, ``limits`` bound every resource); the page
(static/: plain ES modules, entry ``main.js``) holds one socket per tab (``channel``), whose
``session.Session`` lives as long as it (``registry``); the other routes are ``web``'s table,
behind the checks of ``guard``.
"""

from shapespace.explorer.server import make_server
from shapespace.explorer.session import Session, SessionConfig

__all__ = ["Session", "SessionConfig", "make_server"]
