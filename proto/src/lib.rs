//! MSMR's shared formats: messages, key expressions, schemas (being built).
