import { defineConfig } from 'vite';

// The built app goes into the Python package, which serves it (`neuroanimator view`).
export default defineConfig({
  base: './',
  build: {
    outDir: '../src/neuroanimator/viewer_app',
    emptyOutDir: true,
    target: 'es2022',
    chunkSizeWarningLimit: 2000,
  },
});
