"""The per-robot agent: drives one `Robot`, keeps a durable outbox, talks to the fleet over Zenoh.

It imports the fleet's wire protocol (`fleet.protocol`) and the base of Fleet's errors
(`fleet.errors`, which imports nothing), and nothing else of the coordinator.
"""
