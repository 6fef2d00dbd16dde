"""Helpers the tests share, as a package (`from support.waiting import wait_for`), so that no test
imports from conftest.py, which holds the fixtures alone.

    ports           a free loopback port per test
    waiting         poll a condition with a deadline, instead of sleeping a fixed time
    interrupting    an export interrupted part way, from its progress callback
    processes       `fleet` subprocesses that are gone when the test ends
    episodes        wire episodes made to order
    scripted_robot  a robot driver without physics (`fleet agent --driver support.scripted_robot:make_robot`)
    synthetic       a small grasping world with a known per-robot shift, for learning tests
    pg_server       a private PostgreSQL server on loopback
    metrics_scrape  reading a Prometheus text exposition
"""
