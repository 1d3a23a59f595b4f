"""Policies by name: ``catalog.load_policy`` (baselines, shipped agents and schedules, run folders),
open-loop ``schedule``s and their search (``schedule_search``, ``best_schedule``), and the registry of shipped
policies (``shipped`` reads it, ``shipping`` writes it). Its data: ``registry/`` (``manifest.json``,
``<site>/<reward>/<agent>/``) and ``schedules/<site>__<reward>.json``.
"""
