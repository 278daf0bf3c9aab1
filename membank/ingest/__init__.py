"""Ingest: mine hand–object interaction clips into affordance triplets (readers, contact mining, jobs)."""
