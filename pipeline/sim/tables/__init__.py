"""The synthetic world's data tables (categories, parts, tasks), shipped as package data; see README.md here."""
