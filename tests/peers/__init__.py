"""Protocol emulators the real-backend tests talk to through the real client libraries."""
