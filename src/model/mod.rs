//! Learned dynamics models: the feed-forward network, training (one seed or a batched ensemble), export and
//! open-loop validation. Not built yet.
