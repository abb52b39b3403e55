"""The lab's HTTP face: the FastAPI app, its routes, auth, the viser 3D view, the static panel, the uvicorn entry.

Every module that imports fastapi, starlette, uvicorn or viser's server lives here; the rest of
:mod:`softpneu.server` is a library that imports none of them (tests/test_imports.py).
"""
