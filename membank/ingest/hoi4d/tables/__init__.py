"""Official HOI4D tables as package data (see README.md here); loaded by :mod:`membank.ingest.hoi4d.definitions`."""
