"""Notifications: events from the outbox delivered to webhooks and MQTT, at least once.

The shell writes an event and its deliveries in the transaction of the change that causes
it (``app.db.outbox``); the dispatcher here claims due deliveries, hands each to its
channel, and records the outcome with a retry schedule. Channels share one small port
(``Channel``), so webhooks and MQTT differ only in how they send.
"""
