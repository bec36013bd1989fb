"""Recorded data on the wire and on disk: topic names and QoS (`topics`), CDR message conversion
(`messages`, `lab_messages`), episode bags (`bags`: writer, reader, recovery) and `vital collect`
(`collect`: scripted episodes straight to bags). Imports sim_bridge only."""
