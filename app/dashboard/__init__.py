"""The operator dashboard: server-rendered pages; every action goes through the REST API."""
