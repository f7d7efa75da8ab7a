"""The MultiCal monitoring service: the plant's system of record (FastAPI + SQLAlchemy).

``app.main.create_app(settings)`` builds the ASGI app; ``multical serve`` runs it. The library
(``multical``) never imports this package.
"""
