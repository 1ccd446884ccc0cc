//! The simulator service: hosts a batch of environments and steps them on request.
