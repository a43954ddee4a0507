//! Sparse images: runs of consecutive pixels with values, for tangent images that only touch
//! the pixels a parameter moves.

/// `len` consecutive pixels (row-major index) starting at `start`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Span {
    pub start: u32,
    pub len: u32,
}

/// Values stored as f32: a tangent needs ~1e-7 relative precision, not f64's, and halving the
/// storage keeps 40 tangent images of a 720x540 face render under the memory budget.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SparseImage {
    pub width: u32,
    pub height: u32,
    pub spans: Vec<Span>,
    /// One value per pixel of the spans, in span order.
    pub values: Vec<[f32; 3]>,
}

impl SparseImage {
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            spans: Vec::new(),
            values: Vec::new(),
        }
    }

    /// Appends pixel `index` (must exceed every stored index).
    pub fn push(&mut self, index: u32, value: [f32; 3]) {
        match self.spans.last_mut() {
            Some(s) if s.start + s.len == index => s.len += 1,
            _ => self.spans.push(Span {
                start: index,
                len: 1,
            }),
        }
        self.values.push(value);
    }

    /// Appends another sparse image whose pixels all come after this one's.
    pub fn append(&mut self, mut other: SparseImage) {
        let mut spans = other.spans.into_iter();
        if let (Some(last), Some(first)) = (self.spans.last_mut(), spans.as_slice().first())
            && last.start + last.len == first.start
        {
            last.len += first.len;
            spans.next();
        }
        self.spans.extend(spans);
        self.values.append(&mut other.values);
    }

    /// Appends spans (after every stored one) whose values were already stored.
    pub(crate) fn append_spans(&mut self, spans: Vec<Span>) {
        let mut spans = spans.into_iter();
        if let (Some(last), Some(first)) = (self.spans.last_mut(), spans.as_slice().first())
            && last.start + last.len == first.start
        {
            last.len += first.len;
            spans.next();
        }
        self.spans.extend(spans);
    }

    /// Number of stored pixels.
    pub fn nnz(&self) -> usize {
        self.values.len()
    }

    /// Heap bytes held.
    pub fn bytes(&self) -> usize {
        self.spans.capacity() * std::mem::size_of::<Span>()
            + self.values.capacity() * std::mem::size_of::<[f32; 3]>()
    }

    /// `(pixel index, value)` for every stored pixel.
    pub fn iter(&self) -> impl Iterator<Item = (usize, [f32; 3])> + '_ {
        let mut offset = 0usize;
        self.spans.iter().flat_map(move |s| {
            let o = offset;
            offset += s.len as usize;
            (0..s.len as usize).map(move |i| (s.start as usize + i, self.values[o + i]))
        })
    }

    pub fn to_dense(&self) -> Vec<[f64; 3]> {
        let mut out = vec![[0.0; 3]; self.width as usize * self.height as usize];
        for (i, v) in self.iter() {
            out[i] = v.map(f64::from);
        }
        out
    }

    /// Inner product with a dense image.
    pub fn dot(&self, dense: &[[f64; 3]]) -> f64 {
        self.iter()
            .map(|(i, v)| (0..3).map(|c| v[c] as f64 * dense[i][c]).sum::<f64>())
            .sum()
    }

    pub fn shrink_to_fit(&mut self) {
        self.spans.shrink_to_fit();
        self.values.shrink_to_fit();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn push_merges_runs_and_append_joins() {
        let mut a = SparseImage::new(4, 2);
        a.push(1, [1.0, 0.0, 0.0]);
        a.push(2, [2.0, 0.0, 0.0]);
        a.push(5, [3.0, 0.0, 0.0]);
        assert_eq!(a.spans.len(), 2);
        let mut b = SparseImage::new(4, 2);
        b.push(6, [4.0, 0.0, 0.0]);
        b.push(7, [5.0, 0.0, 0.0]);
        a.append(b);
        assert_eq!(
            a.spans,
            vec![Span { start: 1, len: 2 }, Span { start: 5, len: 3 }]
        );
        let dense = a.to_dense();
        assert_eq!(dense[7][0], 5.0);
        assert_eq!(dense[3][0], 0.0);
        let ones = vec![[1.0; 3]; 8];
        assert_eq!(a.dot(&ones), 15.0);
    }
}
