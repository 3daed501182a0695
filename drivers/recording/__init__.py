"""The flight recorder (docs/recording.md): every pipeline input and output as MCAP channels, each with a
schema, written off the control loop; the same channels served live with Foxglove's WebSocket server.

`channels` encodes the pipeline's values (JSON, exact: replay rebuilds the inputs bit for bit), `view`
the Foxglove well-known messages a viewer draws, `writer` the bounded queue, the writer thread and the
sinks (a chunked MCAP file, the live server), `reading` reads a file back, also one cut mid-write.
"""
