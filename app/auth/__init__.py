"""Authentication and authorization: users, roles, sessions, API and gateway tokens."""
