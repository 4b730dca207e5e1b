"""The service layer: asyncio orchestration of stream sessions, config, reload, status, systemd."""
