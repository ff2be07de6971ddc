//! MCAP logging (feature `mcap`). placeholder
