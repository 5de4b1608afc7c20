//! VAP wire protocol: versioned envelopes, messages, teleprograms, key expressions.
