"""The browser control panel's static files (index.html, api.js, app.js, sweeps.js, style.css, vendor/).

A package only so that the files travel in the wheel as package data; :mod:`softpneu.server.api.web` serves them
from :data:`softpneu.server.api.web.WEB_DIR` (found with ``importlib.resources``, so the checkout is not needed).
"""
